"""Alignment: a reconstructed face brought to a canonical, pose-corrected grid.

The canonical frame is defined by the face itself, so that every capture of a person
lands on the same grid whatever the pose:

- origin: the nose tip, the most protruding point of the symmetry profile;
- z axis: the direction of the *vector area* of the skin within ``radius_mm`` of the
  nose tip (the integral of the surface normal over that patch, a pose-covariant
  "facing direction"). The patch is taken on the canonical (u, v) grid and completed
  by its mirror image (a cell without surface takes the mirrored normal of its mirror
  cell), so that its support is symmetric and its vector area lies in the symmetry
  plane even when one side of the face has no values;
- x axis: the normal of the face's symmetry plane (found by mirroring the surface
  about candidate planes that contain the z axis and minimising the robust difference
  between the normals and their mirror images), pointing to the image's right;
  y = z × x points up.

The holes of the valid region (eyes, nostrils, and whatever the reconstruction masked
inside the face's outline: on some faces a shadowed or glossy flank of the nose, or its
tip) are first filled by thin-plate interpolation of the height, and the alignment
measures the filled surface; only reconstructed values are carried to the grid. Without
the filling, a one-sided hole next to the nose moves the most convex cap and the
profile's highest point to the hole's rim and turns the vector area toward the side
that is present: on the synthetic booth's PCA faces, whose reconstructions often lack a
nose flank, frames were off by up to ~18 degrees of yaw and ~20 mm.

Nose-tip candidates are the most convex caps at the nose's scale (minima of the
height's larger principal curvature, computed from the normals); the most convex one is
kept unless another's surroundings are far more mirror-symmetric and face the camera far
more squarely (the candidates' axes are the vector areas of the skin within a sphere of
``radius_mm``, before any symmetry is known); nose tip, z axis and symmetry plane are
then refined together for a few iterations. The surface is then
resampled on a regular (u, v) grid of the canonical frame by casting rays along its z
axis into the source height map (Newton's method on the height, with the slope taken
from the normals), normals are rotated into the canonical frame, and the mask is
carried (a cell is valid when its four source neighbours are).

Source coordinates: x = column * mm_per_pixel (to the right), y = -row * mm_per_pixel
(up), z = height in mm (toward the camera). The camera is treated as orthographic at
``mm_per_pixel`` (at 2 m, the face's depth of about 10 cm changes the scale by ±2.5 %).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage, optimize, sparse
from scipy.sparse import linalg as sparse_linalg

from _checks import check_array, check_mask, check_normals, check_same_shape


@dataclass(frozen=True)
class AlignedFace:
    """A face on the canonical grid.

    Grid cell ``(i, j)`` sits at canonical ``u = u0 + j * spacing_mm`` (to the face's
    left as seen by the camera, i.e. the image's right) and ``v = v0 - i * spacing_mm``
    (up); the row index grows downward, so v = -row, as in the images.

    Attributes
    ----------
    normals : ndarray of shape (G, G, 3), float32
        Unit normals in the canonical frame (x right, y up, z out of the face); NaN
        outside ``mask``.
    albedo : ndarray of shape (G, G), float32
        Albedo; NaN outside ``mask`` (everywhere when no albedo was given).
    height : ndarray of shape (G, G), float32
        Canonical z in mm (0 at the nose tip, negative behind it); NaN outside ``mask``.
    mask : ndarray of shape (G, G), bool
    spacing_mm : float
        Grid spacing.
    origin_mm : tuple of float
        Canonical (u, v) of cell (0, 0).
    rotation : ndarray of shape (3, 3)
        Rows are the canonical x, y, z axes in source (camera) coordinates: a source
        vector ``p`` has canonical coordinates ``rotation @ p``.
    yaw, pitch, roll : float
        The pose in degrees, decomposed as ``rotation.T = Rz(roll) Ry(yaw) Rx(pitch)``
        (yaw: the face turns toward the image's right; pitch: it tilts up; roll:
        counter-clockwise in the image). Pitch is relative to the face's own vector-area
        axis, which differs between people by a few degrees.
    nose_tip_px : tuple of float
        (row, column) of the nose tip in the source image (sub-pixel).
    nose_tip_mm : ndarray of shape (3,)
        The nose tip in source coordinates.
    asymmetry_mm : float
        RMS height difference between the surface and its mirror image near the nose
        (a quality figure: a few tenths of a mm for a well-found plane).
    asymmetry_deg : float
        Median angle between the normals and their mirror images there, in degrees.
    """

    normals: np.ndarray
    albedo: np.ndarray
    height: np.ndarray
    mask: np.ndarray
    spacing_mm: float
    origin_mm: tuple
    rotation: np.ndarray
    yaw: float
    pitch: float
    roll: float
    nose_tip_px: tuple
    nose_tip_mm: np.ndarray
    asymmetry_mm: float
    asymmetry_deg: float
    landmarks: dict = field(default_factory=dict)

    @property
    def pose(self) -> dict:
        """``{"yaw", "pitch", "roll"}`` in degrees."""
        return {"yaw": self.yaw, "pitch": self.pitch, "roll": self.roll}


# ----------------------------------------------------------------------- sampling


def _smooth(values, valid, sigma):
    """NaN-aware Gaussian smoothing inside ``valid`` (normalised convolution)."""
    if sigma <= 0:
        return np.where(valid[..., None] if values.ndim == 3 else valid, values, np.nan)
    w = ndimage.gaussian_filter(valid.astype(np.float64), sigma, mode="constant")
    if values.ndim == 3:
        out = np.empty_like(values, dtype=np.float64)
        for c in range(values.shape[2]):
            num = ndimage.gaussian_filter(
                np.where(valid, values[..., c], 0.0), sigma, mode="constant"
            )
            out[..., c] = np.where(valid, num / np.maximum(w, 1e-12), np.nan)
        return out
    num = ndimage.gaussian_filter(np.where(valid, values, 0.0), sigma, mode="constant")
    return np.where(valid, num / np.maximum(w, 1e-12), np.nan)


def _bilinear(img, rows, cols):
    """Bilinear samples of ``img`` (H, W[, C]) at float positions; NaN outside or near NaN.

    A position needs its four neighbours inside the image (NaN on the last row and
    column too); a NaN neighbour makes the sample NaN, whatever its weight.
    """
    H, W = img.shape[:2]
    r0 = np.floor(rows)
    c0 = np.floor(cols)
    inside = np.isfinite(rows) & np.isfinite(cols) & (r0 >= 0) & (c0 >= 0)
    inside &= (r0 <= H - 2) & (c0 <= W - 2)
    at = np.stack([np.where(inside, rows, 0.0), np.where(inside, cols, 0.0)])
    if img.ndim == 3:
        v = np.stack(
            [
                ndimage.map_coordinates(img[..., c], at, order=1, prefilter=False)
                for c in range(img.shape[2])
            ],
            axis=-1,
        )
        return np.where(inside[..., None], v, np.nan)
    return np.where(inside, ndimage.map_coordinates(img, at, order=1, prefilter=False), np.nan)


def _fill_holes(height, valid, s):
    """Heights and normals inside the holes of ``valid``, by thin-plate interpolation.

    A hole is a region without values that the face's outline encloses (eyes, nostrils,
    and the shadows and highlights the reconstruction masks out: on some faces the
    whole flank of the nose, or its tip). The filled height minimises the squared
    Laplacian over the holes and their one-pixel ring, given the heights around them,
    so slopes continue smoothly across a hole; the filled normals are those of the
    filled height.

    Returns ``(height, normals, holes)``: the height (H, W) with the holes filled
    (unchanged elsewhere), the normals (H, W, 3) of the filled height (to be used in the
    holes only; None when there is no hole) and the hole mask.
    """
    holes = ndimage.binary_fill_holes(valid) & ~valid
    if not holes.any():
        return height, None, holes
    H, W = valid.shape
    n_unknown = int(holes.sum())
    index = np.full((H, W), -1, dtype=np.intp)
    index[holes] = np.arange(n_unknown)
    domain = valid | holes
    padded = np.pad(domain, 1)
    four = padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:]
    rows, cols = np.nonzero(ndimage.binary_dilation(holes) & domain & four)
    known = np.where(valid, height, 0.0)
    eq = np.arange(rows.size)
    a_rows, a_cols, a_vals = [], [], []
    b = np.zeros(rows.size)
    for dr, dc, wgt in ((0, 0, -4.0), (-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0)):
        rr, cc = rows + dr, cols + dc
        unknown = holes[rr, cc]
        a_rows.append(eq[unknown])
        a_cols.append(index[rr[unknown], cc[unknown]])
        a_vals.append(np.full(int(unknown.sum()), wgt))
        b[~unknown] -= wgt * known[rr[~unknown], cc[~unknown]]
    A = sparse.csr_matrix(
        (np.concatenate(a_vals), (np.concatenate(a_rows), np.concatenate(a_cols))),
        shape=(rows.size, n_unknown),
    )
    # Every unknown has its own equation, so A has full column rank; the tiny ridge
    # only guards the factorisation against round-off.
    AtA = (A.T @ A + 1e-9 * sparse.identity(n_unknown)).tocsc()
    x = sparse_linalg.spsolve(AtA, A.T @ b)
    filled = height.copy()
    filled[holes] = x
    d_row, d_col = np.gradient(np.where(domain, filled, 0.0))
    g = np.stack([-d_col / s, d_row / s, np.ones_like(filled)], axis=-1)  # (-dh/dx, -dh/dy, 1)
    normals = g / np.linalg.norm(g, axis=-1, keepdims=True)
    return filled, normals, holes


class _Surface:
    """The (cropped, smoothed) source surface with its sampling helpers.

    ``h`` and ``n`` (height and normals) have the holes of the valid region filled
    (:func:`_fill_holes`), so that the geometry the alignment measures (nose tip,
    facing axis, symmetry) does not depend on which patches of skin the reconstruction
    happened to mask; ``n_out`` and ``a`` (normals and albedo carried to the grid) and
    ``real`` (their mask) hold only the reconstructed values.
    """

    def __init__(self, height, normals, albedo, valid, s, r0, c0, sigma_px):
        self.s = float(s)
        self.r0, self.c0 = r0, c0
        self.real = valid
        filled, fill_normals, holes = _fill_holes(height, valid, self.s)
        self.holes = holes
        self.valid = valid | holes
        self.h = _smooth(filled, self.valid, sigma_px)
        n_real = _smooth(normals, valid, sigma_px)
        self.n_out = n_real / np.linalg.norm(n_real, axis=2, keepdims=True)
        if holes.any():
            n = _smooth(np.where(holes[..., None], fill_normals, normals), self.valid, sigma_px)
            self.n = n / np.linalg.norm(n, axis=2, keepdims=True)
        else:
            self.n = self.n_out
        self.a = None if albedo is None else _smooth(albedo, valid, sigma_px)

    def points(self):
        rows, cols = np.nonzero(self.valid)
        P = np.stack([cols * self.s, -rows * self.s, self.h[rows, cols]], axis=1)
        return P, self.n[rows, cols], rows, cols

    def cast(self, R, tip, u, v, n_iter=12, tol=0.01):
        """Intersect rays along canonical z through canonical (u, v) with the surface.

        Returns canonical w and the source (row, col) of each hit (NaN where none).
        """
        dz = R[2]
        base = tip + u[..., None] * R[0] + v[..., None] * R[1]
        w = np.zeros(u.shape)
        for _ in range(n_iter):
            P = base + w[..., None] * dz
            rows, cols = -P[..., 1] / self.s, P[..., 0] / self.s
            h = _bilinear(self.h, rows, cols)
            n = _bilinear(self.n, rows, cols)
            f = P[..., 2] - h
            nd = np.einsum("...k,k->...", n, dz)
            step = f * n[..., 2] / np.maximum(nd, 0.05)
            w = w - np.clip(step, -20.0, 20.0)
            if np.nanmax(np.abs(f), initial=0.0) < tol:
                break
        P = base + w[..., None] * dz
        rows, cols = -P[..., 1] / self.s, P[..., 0] / self.s
        f = P[..., 2] - _bilinear(self.h, rows, cols)
        ok = np.isfinite(f) & (np.abs(f) < 10 * tol)
        w = np.where(ok, w, np.nan)
        return w, np.where(ok, rows, np.nan), np.where(ok, cols, np.nan)


# --------------------------------------------------------------------- the steps


def _drop_spikes(height, valid, sigma_px, tol_mm, rounds=2):
    """Remove pixels whose height departs from its smoothed neighbourhood by > ``tol_mm``.

    Integrated reconstructions can carry spikes where the normals fail (grazing edges,
    shadows); they would be taken for the nose tip or distort the mirror fit. Two
    rounds, since a big spike also lifts its neighbours' smoothed height.
    """
    v = valid.copy()
    for _ in range(rounds):
        sm = _smooth(height, v, sigma_px)
        bad = v & (np.abs(height - sm) > tol_mm)
        if not bad.any():
            break
        v &= ~bad
    return v


def _initial_tips(surf, sigma_px, margin_px, separation_px, n_candidates=4):
    """Nose-tip candidates: the most convex caps at the nose's scale, best first.

    The curvatures come from the derivatives of the height gradient
    ``(-n_x / n_z, -n_y / n_z)`` smoothed over ``sigma_px``, computed from the normals,
    not the height, so that integration artefacts (spikes next to holes or at grazing
    edges) do not take the place of the nose. Candidates lie at least ``margin_px`` inside the face's outer
    outline (holes such as eyes and nostrils do not count as outline: the nose tip sits
    next to the nostrils); candidates are at least ``separation_px`` apart.
    """
    n = surf.n
    nz = np.clip(n[..., 2], 0.2, None)
    gx = _smooth(-n[..., 0] / nz, surf.valid, sigma_px)
    gy = _smooth(-n[..., 1] / nz, surf.valid, sigma_px)
    # Hessian of the height (per pixel; d/dy = -d/drow); a cap like the nose tip is
    # convex in every direction, a ridge (a jaw-line crease) only across it, so the
    # score is the larger (less convex) principal curvature, to be minimised.
    hxx = np.gradient(gx, axis=1)
    hyy = -np.gradient(gy, axis=0)
    hxy = 0.5 * (-np.gradient(gx, axis=0) + np.gradient(gy, axis=1))
    lam_max = 0.5 * (hxx + hyy) + np.sqrt(0.25 * (hxx - hyy) ** 2 + hxy**2)
    outline = ndimage.binary_fill_holes(surf.valid)
    inner = ndimage.binary_erosion(outline, iterations=max(2, int(margin_px))) & surf.valid
    inner &= np.isfinite(lam_max)
    if not inner.any():
        raise ValueError("no face found: no pixel lies well inside the face outline")
    lam_max = np.where(inner, lam_max, np.inf)
    rr, cc = np.mgrid[0 : lam_max.shape[0], 0 : lam_max.shape[1]]
    tips = []
    for _ in range(int(n_candidates)):
        i = int(np.argmin(lam_max))
        if not np.isfinite(lam_max.flat[i]) or lam_max.flat[i] >= 0:
            break  # no convex cap left
        r, c = np.unravel_index(i, lam_max.shape)
        tips.append(np.array([c * surf.s, -r * surf.s, surf.h[r, c]]))
        lam_max[(rr - r) ** 2 + (cc - c) ** 2 < separation_px**2] = np.inf
    if not tips:
        raise ValueError("no face found: no convex cap (nose) inside the face outline")
    return tips


def _facing_axis(P, N, tip, radius):
    """Unit vector area of the skin within ``radius`` mm of ``tip``."""
    inside = np.sum((P - tip) ** 2, axis=1) < radius**2
    if inside.sum() < 50:
        raise ValueError(
            f"no face found: only {int(inside.sum())} valid pixels lie within {radius:g} mm "
            "of the nose tip candidate"
        )
    n = N[inside]
    a = (n / np.clip(n[:, 2:3], 0.2, None)).sum(axis=0)
    return a / np.linalg.norm(a)


def _frame_from_z(z, x_hint):
    x = x_hint - np.dot(x_hint, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _patch(surf, R, tip, radius, spacing):
    """The surface within ``radius`` (in u, v) of ``tip`` on a square grid of frame ``R``.

    The grid's columns are symmetric about u = 0 (column ``j`` and ``-1 - j`` are mirror
    images), its rows run from v = +radius down. Returns ``U, V, W`` (canonical
    coordinates; W is NaN where there is no valid surface), the canonical normals ``Nc``
    of shape (K, K, 3) and ``valid`` (K, K).
    """
    k = int(np.floor(radius / spacing))
    t = spacing * np.arange(-k, k + 1)
    V, U = np.meshgrid(t[::-1], t, indexing="ij")
    W, rr, cc = surf.cast(R, tip, U, V)
    W = np.where(U**2 + V**2 < radius**2, W, np.nan)
    Nc = _bilinear(surf.n, rr, cc) @ R.T  # canonical normals on the grid
    valid = np.isfinite(W) & np.all(np.isfinite(Nc), axis=-1)
    if valid.sum() < 100:
        raise ValueError("no face found: too little surface around the nose tip candidate")
    W = np.where(valid, W, np.nan)
    Nc = np.where(valid[..., None], Nc, np.nan)
    return U, V, W, Nc, valid


def _symmetric_axis(surf, R, tip, radius, spacing):
    """The facing axis of the patch around ``tip`` completed by its mirror image.

    ``R``'s x axis is taken as the normal of the symmetry plane (through ``tip``). A
    surface cell whose mirror cell has no value (a masked shadow or highlight on one
    side of the nose, a cheek hidden by the pose) gets the mirrored normal of its
    mirror cell, so that the vector area is that of a symmetric support. The plain
    vector area of the valid skin is biased toward the side that is present: one
    missing side of the nose turns the axis by up to ~15 degrees in yaw, where the
    completed patch keeps the axis in the symmetry plane.

    Returns the unit axis in source coordinates and the share of the patch's cells
    that were completed from their mirror.
    """
    U, V, W, Nc, valid = _patch(surf, R, tip, radius, spacing)
    mirror = Nc[:, ::-1] * np.array([-1.0, 1.0, 1.0])
    mvalid = valid[:, ::-1]
    n = np.where(valid[..., None], Nc, mirror)
    use = valid | mvalid
    n = n[use]
    a = (n / np.clip(n[:, 2:3], 0.2, None)).sum(axis=0)
    a = R.T @ (a / np.linalg.norm(a))
    filled = float(np.sum(use & ~valid) / max(int(use.sum()), 1))
    return a, filled


def _symmetry(surf, R, tip, radius, spacing, coarse=True):
    """Roll angle and offset of the symmetry line in the (u, v) plane, and residuals.

    The surface around the tip is sampled on a (u, v) grid of the current frame; for a
    candidate line (normal ``m = (cos theta, sin theta)``, offset ``d``) every sample's
    canonical normal is compared with the mirrored normal at its mirror position. The
    normals carry the symmetry signal (they flip across the midline of the nose) and,
    unlike an integrated height, do not accumulate low-frequency distortions. The cost
    is robust (Cauchy) so that expressions and holes do not pull the plane.

    Returns theta (rad), d (mm), the RMS height asymmetry (mm) and the median normal
    asymmetry (degrees) at the optimum.
    """
    U, V, W, Nc, valid = _patch(surf, R, tip, radius, spacing)
    uu, vv, ww, nn = U[valid], V[valid], W[valid], Nc[valid]

    def mirrored(theta, d):
        m = np.array([np.cos(theta), np.sin(theta)])
        dist = uu * m[0] + vv * m[1] - d
        mu, mv = uu - 2 * dist * m[0], vv - 2 * dist * m[1]
        rows, cols = (radius - mv) / spacing, (mu + radius) / spacing
        nm = _bilinear(Nc, rows, cols)
        m3 = np.array([m[0], m[1], 0.0])
        nm = nm - 2 * (nm @ m3)[:, None] * m3  # mirror the vectors too
        return _bilinear(W, rows, cols), nm

    def cost(x):
        if abs(x[0]) > np.deg2rad(20.0) or abs(x[1]) > 15.0:
            return 1e6  # outside the poses and offsets the booth can produce
        _, nm = mirrored(x[0], x[1])
        ok = np.all(np.isfinite(nm), axis=1)
        if ok.sum() < 0.3 * ww.size:
            return 1e6
        r2 = np.sum((nn[ok] - nm[ok]) ** 2, axis=1)
        return float(np.mean(np.log1p(r2 / 0.1**2)))  # scale 0.1 ~ 6 degrees

    if coarse:  # first round: the roll may be anywhere in the range the booth sees
        best = min(
            ((th, d) for th in np.deg2rad([-8.0, -4.0, 0.0, 4.0, 8.0]) for d in (-4.0, 0.0, 4.0)),
            key=lambda x: cost(np.array(x)),
        )
        step_deg, step_mm = 2.0, 2.0
    else:  # later rounds start from the previous plane
        best, step_deg, step_mm = (0.0, 0.0), 0.5, 0.5
    x0 = np.array(best)
    simplex = np.array([x0, x0 + [np.deg2rad(step_deg), 0.0], x0 + [0.0, step_mm]])
    res = optimize.minimize(
        cost,
        x0,
        method="Nelder-Mead",
        options={"xatol": 2e-4, "fatol": 1e-7, "initial_simplex": simplex},
    )
    theta, d = res.x
    wm, nm = mirrored(theta, d)
    ok = np.isfinite(wm)
    rms = float(np.sqrt(np.mean((ww[ok] - wm[ok]) ** 2)))
    okn = np.all(np.isfinite(nm), axis=1)
    dot = np.clip(np.sum(nn[okn] * nm[okn], axis=1), -1, 1)
    ang = float(np.degrees(np.median(np.arccos(dot))))
    return float(theta), float(d), rms, ang


def _tip_on_profile(surf, R, tip, search_mm, spacing):
    """The highest point (max canonical z) of the profile u = 0 near v = 0, sub-sample."""
    v = np.arange(-search_mm, search_mm + spacing / 4, spacing / 2)
    w, _, _ = surf.cast(R, tip, np.zeros_like(v), v)
    if not np.isfinite(w).any():
        raise ValueError("no face found: the symmetry profile has no surface near the nose")
    i = int(np.nanargmax(w))
    dv = 0.0
    if 0 < i < v.size - 1 and np.all(np.isfinite(w[i - 1 : i + 2])):
        a, b, c = w[i - 1], w[i], w[i + 1]
        den = a - 2 * b + c
        if den < 0:
            dv = 0.5 * (a - c) / den * (v[1] - v[0])
    vt = v[i] + dv
    wt, _, _ = surf.cast(R, tip, np.array([0.0]), np.array([vt]))
    wt = float(wt[0]) if np.isfinite(wt[0]) else float(w[i])
    return tip + vt * R[1] + wt * R[2]


def _euler(R):
    """(yaw, pitch, roll) in degrees with R.T = Rz(roll) Ry(yaw) Rx(pitch)."""
    M = R.T
    yaw = np.degrees(-np.arcsin(np.clip(M[2, 0], -1, 1)))
    pitch = np.degrees(np.arctan2(M[2, 1], M[2, 2]))
    roll = np.degrees(np.arctan2(M[1, 0], M[0, 0]))
    return float(yaw), float(pitch), float(roll)


def _checked_inputs(height, normals, mask, mm_per_pixel, albedo, grid_size, extent_mm, radius_mm):
    """Checked arrays of :func:`align_face`, the pixels to use and the scalars.

    Returns ``(height, normals, albedo or None, valid, mm_per_pixel, grid_size)``;
    ``valid`` is the mask's pixels with finite values, spikes removed.
    """
    h = check_array("height", height, ndim=2)
    n = check_normals("normals", normals)
    check_same_shape(height=h, normals=n[..., 0])
    m = check_mask("mask", mask, h.shape)
    a = None
    if albedo is not None:
        a = check_array("albedo", albedo, ndim=2, dtype=np.float64)
        check_same_shape(height=h, albedo=a)
    s = float(mm_per_pixel)
    if not (np.isfinite(s) and s > 0):
        raise ValueError(f"mm_per_pixel must be a positive number; got {mm_per_pixel}")
    G = int(grid_size)
    if G < 4:
        raise ValueError(f"grid_size must be >= 4; got {grid_size}")
    if not float(extent_mm) > 0 or not float(radius_mm) > 0:
        raise ValueError(
            f"extent_mm and radius_mm must be positive; got {extent_mm} and {radius_mm}"
        )
    valid = m & np.isfinite(h) & np.all(np.isfinite(n), axis=2)
    if a is not None:
        valid &= np.isfinite(a)
    if valid.sum() < 200:
        raise ValueError(f"no face found: only {int(valid.sum())} valid pixels in mask")
    valid = _drop_spikes(h, valid, 5.0 / s, 25.0)
    return h, n, a, valid, s, G


def _cropped_surface(h, n, a, valid, s, spacing):
    """The :class:`_Surface` of the valid pixels' bounding box (3 pixels of margin)."""
    rows, cols = np.nonzero(valid)
    pad = 3
    r0, r1 = max(rows.min() - pad, 0), min(rows.max() + pad + 1, h.shape[0])
    c0, c1 = max(cols.min() - pad, 0), min(cols.max() + pad + 1, h.shape[1])
    crop = np.s_[r0:r1, c0:c1]
    sigma_px = 0.4 * spacing / s if spacing > 1.5 * s else 0.0
    return _Surface(
        h[crop].astype(np.float64),
        n[crop].astype(np.float64),
        None if a is None else a[crop],
        valid[crop],
        s,
        r0,
        c0,
        sigma_px,
    )


def _pick_nose_tip(surf, P, N, radius, sym_spacing, max_tilt_deg):
    """The first nose tip and face frame: the best-scoring convex cap; ``(tip, R)``."""
    s = surf.s
    # Several convex caps may compete (chin, cheek creases of a mesh outline): keep the
    # most convex one whose score (median normal asymmetry + tilt of the facing axis, in
    # degrees) is within 15 degrees of the best candidate's.
    found = []
    for cand in _initial_tips(surf, 6.0 / s, 25.0 / s, 25.0 / s):
        try:
            z = _facing_axis(P, N, cand, radius)
        except ValueError:
            continue
        if z[2] < np.cos(np.deg2rad(max_tilt_deg)):
            continue
        Rc = _frame_from_z(z, np.array([1.0, 0.0, 0.0]))
        try:
            sym_deg = _symmetry(surf, Rc, cand, radius, sym_spacing, coarse=True)[3]
        except ValueError:
            continue
        tilt_deg = float(np.degrees(np.arccos(np.clip(z[2], -1.0, 1.0))))
        found.append((sym_deg + tilt_deg, cand, Rc))
    if not found:
        raise ValueError(
            f"no face found: no nose-tip candidate with skin facing the camera within "
            f"{max_tilt_deg:g} degrees around it"
        )
    best = min(f[0] for f in found)
    _, tip, R = next(f for f in found if f[0] <= best + 15.0)  # most convex acceptable
    return tip, R


def _refine_pose(surf, P, N, tip, R, radius, sym_spacing, n_iter):
    """Rounds of symmetry plane, facing axis and nose tip; ``(tip, R, rms, sym_deg)``."""
    rms = sym_deg = np.nan
    z = _facing_axis(P, N, tip, radius)
    R = _frame_from_z(z, R[0])
    for it in range(max(1, int(n_iter))):
        theta, d, rms, sym_deg = _symmetry(surf, R, tip, radius, sym_spacing, coarse=it == 0)
        x = np.cos(theta) * R[0] + np.sin(theta) * R[1]
        R = _frame_from_z(z, x)
        tip = tip + d * R[0]
        # The axis of the patch completed by its mirror image (a side of the face
        # without values does not turn it), then x made orthogonal to it again.
        z_new, _ = _symmetric_axis(surf, R, tip, radius, sym_spacing)
        turn = float(np.degrees(np.arccos(np.clip(np.dot(z, z_new), -1.0, 1.0))))
        z = z_new
        R = _frame_from_z(z, R[0])
        new_tip = _tip_on_profile(surf, R, tip, 12.0, sym_spacing)
        moved = np.linalg.norm(new_tip - tip)
        tip = new_tip
        if moved < 0.05 and abs(theta) < 1e-4 and abs(d) < 0.05 and turn < 0.05:
            break
    return tip, R, rms, sym_deg


def _sample_grid(surf, R, tip, u0, v0, spacing, G):
    """Height, normals and albedo on the G x G canonical grid; ``(W, nn, alb, ok)``."""
    jj, ii = np.meshgrid(np.arange(G), np.arange(G))
    U = u0 + jj * spacing
    V = v0 - ii * spacing
    W, rr, cc = surf.cast(R, tip, U, V)
    ok = np.isfinite(W)
    vmask = _bilinear(surf.real.astype(np.float64), rr, cc)
    ok &= np.nan_to_num(vmask) > 0.999
    nn = _bilinear(surf.n_out, rr, cc) @ R.T
    nn /= np.linalg.norm(nn, axis=-1, keepdims=True)
    ok &= np.all(np.isfinite(nn), axis=-1)
    if surf.a is not None:
        alb = _bilinear(surf.a, rr, cc)
        ok &= np.isfinite(alb)
    else:
        alb = np.full(W.shape, np.nan)
    return W, nn, alb, ok


# ------------------------------------------------------------------------ public


def align_face(
    height,
    normals,
    mask,
    mm_per_pixel,
    albedo=None,
    *,
    grid_size=64,
    extent_mm=170.0,
    centre_mm=(0.0, 5.0),
    radius_mm=70.0,
    n_iter=3,
    max_tilt_deg=35.0,
):
    """Bring a reconstructed face to the canonical grid (pose corrected, fixed size).

    Parameters
    ----------
    height : ndarray of shape (H, W)
        Height toward the camera in mm; NaN where there is no value.
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the camera; y = -row); NaN where none.
    mask : ndarray of shape (H, W), bool
        The skin pixels to use (no hair, eyes, clothes).
    mm_per_pixel : float
        Pixel size at the face.
    albedo : ndarray of shape (H, W), optional
        Carried to the grid when given.
    grid_size : int
        G: the output grid is G × G.
    extent_mm : float
        Side of the square the grid covers, in mm.
    centre_mm : tuple of float
        Canonical (u, v) of the grid's centre, relative to the nose tip (default 5 mm
        above it: the grid spans the chin to the brows).
    radius_mm : float
        Radius of the sphere around the nose tip whose skin defines the z axis and
        where symmetry is measured.
    n_iter : int
        Refinement rounds of nose tip, z axis and symmetry plane.
    max_tilt_deg : float
        Largest angle between the face's facing axis and the camera axis accepted for a
        nose-tip candidate (pose plus the person's own axis).

    Returns
    -------
    AlignedFace

    Raises
    ------
    ValueError
        For malformed inputs, or "no face found" when the surface lacks a nose-like
        protrusion with skin around it.
    """
    h, n, a, valid, s, G = _checked_inputs(
        height, normals, mask, mm_per_pixel, albedo, grid_size, extent_mm, radius_mm
    )
    spacing = float(extent_mm) / G
    surf = _cropped_surface(h, n, a, valid, s, spacing)
    P, N, _, _ = surf.points()
    radius = float(radius_mm)
    sym_spacing = max(2.0, 2 * s)
    tip, R = _pick_nose_tip(surf, P, N, radius, sym_spacing, max_tilt_deg)
    tip, R, rms, sym_deg = _refine_pose(surf, P, N, tip, R, radius, sym_spacing, n_iter)
    u0 = float(centre_mm[0]) - extent_mm / 2 + spacing / 2
    v0 = float(centre_mm[1]) + extent_mm / 2 - spacing / 2
    W, nn, alb, ok = _sample_grid(surf, R, tip, u0, v0, spacing, G)
    yaw, pitch, roll = _euler(R)
    r0, c0 = surf.r0, surf.c0
    tip_px = (-tip[1] / s + r0, tip[0] / s + c0)
    tip_mm = np.array([tip[0] + c0 * s, tip[1] - r0 * s, tip[2]])
    plane_normal = R[0].copy()
    return AlignedFace(
        normals=np.where(ok[..., None], nn, np.nan).astype(np.float32),
        albedo=np.where(ok, alb, np.nan).astype(np.float32),
        height=np.where(ok, W, np.nan).astype(np.float32),
        mask=ok,
        spacing_mm=spacing,
        origin_mm=(u0, v0),
        rotation=R,
        yaw=yaw,
        pitch=pitch,
        roll=roll,
        nose_tip_px=(float(tip_px[0]), float(tip_px[1])),
        nose_tip_mm=tip_mm,
        asymmetry_mm=rms,
        asymmetry_deg=sym_deg,
        landmarks={
            "nose_tip_grid": ((v0 - 0.0) / spacing, (0.0 - u0) / spacing),
            "symmetry_plane_normal": plane_normal,
            "symmetry_plane_point_mm": tip_mm,
        },
    )
