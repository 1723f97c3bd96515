"""The reference sphere: its outline (sub-pixel centre and radius), its normals, usable pixels.

Axis convention: x to the image's right, y up, z toward the camera; the row index grows
downward, so y = -row. Pixel ``(row, col)`` has its centre at ``(col, row)`` in image
coordinates; a sphere of centre ``(cx, cy)`` (column, row) and radius ``r`` pixels has,
under orthographic viewing, the normal ``((col - cx) / r, -(row - cy) / r, z)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from _checks import check_array, check_mask, float_dtype


@dataclass(frozen=True)
class SphereOutline:
    """A sphere's outline in the image.

    Attributes
    ----------
    center : tuple of float
        ``(cx, cy)``: column and row of the centre, in pixels (sub-pixel).
    radius : float
        Radius in pixels.
    rms : float
        RMS distance of the outline points used to the fitted circle, in pixels.
    n_points : int
        Number of sub-pixel outline points used by the fit.
    """

    center: tuple[float, float]
    radius: float
    rms: float
    n_points: int


def find_sphere(frames, *, mask=None, threshold: float = 0.1) -> SphereOutline:
    """Find the outline of a bright sphere on a dark background, with sub-pixel accuracy.

    The image used is the per-pixel maximum over the frames (every visible part of the
    sphere is lit by some light), or ``mask`` when given. Its level set at ``threshold``
    between the background and the sphere's level is traced with linear interpolation
    between neighbouring pixels (sub-pixel outline points), restricted to the largest
    bright connected region; a circle is fitted algebraically and refined by geometric
    least squares with outlier trimming (points on a dark terminator or a cast shadow
    are dropped).

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W) or (H, W)
        Images of the sphere (dark frame subtracted).
    mask : ndarray of shape (H, W), optional
        A boolean mask of the sphere; when given, its outline is used instead.
    threshold : float
        Level of the outline between background (0) and the sphere's bright level (1).
        Low values keep the limb, which is dark under lights near the camera.

    Returns
    -------
    SphereOutline
    """
    arr = check_array("frames", frames, ndim=(2, 3))
    if mask is not None:
        m = check_mask("mask", mask, arr.shape[-2:])
        img = ndimage.gaussian_filter(m.astype(np.float64), 0.7)
        level = 0.5
        region = m
    else:
        if not 0 < threshold < 1:
            raise ValueError(f"threshold must be in (0, 1); got {threshold}")
        img = arr.max(axis=0) if arr.ndim == 3 else arr
        img = np.nan_to_num(img.astype(np.float64), nan=0.0)
        bg = float(np.percentile(img, 10))
        fg = float(np.percentile(img, 99.5))
        if not fg > bg:
            raise ValueError("frames show no bright sphere: the image is flat")
        level = bg + threshold * (fg - bg)
        binary = img > level
        labels, n_lab = ndimage.label(binary)
        if n_lab == 0:
            raise ValueError("frames show no bright sphere above the threshold")
        sizes = ndimage.sum(binary, labels, index=np.arange(1, n_lab + 1))
        region = ndimage.binary_fill_holes(labels == (1 + int(np.argmax(sizes))))
    near = ndimage.binary_dilation(region, iterations=2) & ~ndimage.binary_erosion(
        region, iterations=2
    )
    pts = _level_crossings(img, level, near)
    if pts.shape[0] < 8:
        raise ValueError(f"found only {pts.shape[0]} outline points; cannot fit a circle")
    cx, cy, r = _fit_circle_algebraic(pts)
    keep = np.ones(pts.shape[0], dtype=bool)
    for _ in range(6):
        cx, cy, r = _fit_circle_geometric(pts[keep], cx, cy, r)
        d = np.abs(np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r)
        scale = max(1.4826 * np.median(d[keep]), 0.05)
        new_keep = d < 3.0 * scale
        if new_keep.sum() < 8 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    d = np.hypot(pts[keep, 0] - cx, pts[keep, 1] - cy) - r
    return SphereOutline(
        center=(float(cx), float(cy)),
        radius=float(r),
        rms=float(np.sqrt(np.mean(d**2))),
        n_points=int(keep.sum()),
    )


def _level_crossings(img, level, near):
    """Sub-pixel points (col, row) where ``img`` crosses ``level`` between 4-neighbours."""
    pts = []
    for axis in (0, 1):
        a = img[:-1, :] if axis == 0 else img[:, :-1]
        b = img[1:, :] if axis == 0 else img[:, 1:]
        ok = near[:-1, :] & near[1:, :] if axis == 0 else near[:, :-1] & near[:, 1:]
        cross = ok & ((a - level) * (b - level) < 0)
        rr, cc = np.nonzero(cross)
        t = (level - a[rr, cc]) / (b[rr, cc] - a[rr, cc])
        if axis == 0:
            pts.append(np.column_stack([cc, rr + t]))
        else:
            pts.append(np.column_stack([cc + t, rr]))
    return np.concatenate(pts).astype(np.float64)


def _fit_circle_algebraic(pts):
    x, y = pts[:, 0], pts[:, 1]
    a = np.column_stack([x, y, np.ones_like(x)])
    sol, *_ = np.linalg.lstsq(a, x**2 + y**2, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    return cx, cy, float(np.sqrt(max(sol[2] + cx**2 + cy**2, 0.0)))


def _fit_circle_geometric(pts, cx, cy, r, n_iter=20):
    for _ in range(n_iter):
        dx, dy = pts[:, 0] - cx, pts[:, 1] - cy
        dist = np.hypot(dx, dy)
        dist = np.where(dist > 0, dist, 1e-12)
        res = dist - r
        jac = np.column_stack([-dx / dist, -dy / dist, -np.ones_like(dist)])
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        cx, cy, r = cx + step[0], cy + step[1], r + step[2]
        if np.max(np.abs(step)) < 1e-9:
            break
    return float(cx), float(cy), float(r)


def sphere_normals(
    shape, center, radius, *, focal=None, principal_point=None, dtype=np.float64
) -> np.ndarray:
    """Normals of a sphere seen orthographically, or through a pinhole camera.

    Parameters
    ----------
    shape : tuple of int
        Image shape ``(H, W)``.
    center : tuple of float
        ``(cx, cy)``: column and row of the outline's centre.
    radius : float
        Radius of the outline in pixels.
    focal : float, optional
        Focal length in pixels. When given, each pixel's ray is intersected with the
        sphere seen under the cone of half-angle ``atan(radius / focal)`` (exact for a
        sphere on the optical axis, whose outline is then a circle); near the limb this
        differs from the orthographic normals by up to the cone's half-angle.
    principal_point : tuple of float, optional
        ``(column, row)`` of the optical axis; default the image centre.

    Returns
    -------
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up = -row, z toward the camera); NaN outside the sphere.
    """
    h, w = (int(s) for s in shape)
    if not radius > 0:
        raise ValueError(f"radius must be positive; got {radius}")
    cx, cy = (float(c) for c in center)
    rows, cols = np.mgrid[0:h, 0:w]
    if focal is None:
        x = (cols - cx) / radius
        y = -(rows - cy) / radius
        rr = x**2 + y**2
        z = np.sqrt(np.clip(1 - rr, 0, None))
        n = np.stack([x, y, z], axis=-1).astype(dtype)
        n[rr >= 1] = np.nan
        return n
    if not focal > 0:
        raise ValueError(f"focal must be positive; got {focal}")
    px, py = ((w - 1) / 2, (h - 1) / 2) if principal_point is None else principal_point
    rays = np.stack([(cols - px) / focal, -(rows - py) / focal, -np.ones((h, w))], axis=-1)
    rays /= np.linalg.norm(rays, axis=-1, keepdims=True)
    c = np.array([(cx - px) / focal, -(cy - py) / focal, -1.0])
    c /= np.linalg.norm(c)
    r_s = np.sin(np.arctan(radius / focal))
    uc = rays @ c
    disc = uc**2 - 1 + r_s**2
    t = uc - np.sqrt(np.clip(disc, 0, None))
    n = ((rays * t[..., None]) - c) / r_s
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n = n.astype(dtype)
    n[disc <= 0] = np.nan
    return n


def sphere_sample_mask(
    frames,
    center,
    radius,
    *,
    rim: float = 0.04,
    saturation=None,
    dark=None,
    mask=None,
):
    """The sphere pixels and per-light samples usable for the shading fit.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Sphere images (dark frame subtracted).
    center, radius
        The outline (see :func:`find_sphere`).
    rim : float
        Width of the excluded rim band as a fraction of the radius (the outline's error
        and the pixels straddling the limb make the normals there unreliable).
    saturation : float, optional
        Samples at or above this value are excluded from their light's fit.
    dark : float, optional
        Pixels at or below this value in every frame are excluded; default 1 % of the
        brightest sample.
    mask : ndarray of shape (H, W), optional
        Further restricts the pixels (e.g. one colour of a checkerboard split).

    Returns
    -------
    pixels : ndarray of shape (H, W) of bool
        Pixels inside the sphere minus the rim band, not dark in all frames.
    sample_ok : ndarray of shape (n_lights, H, W) of bool
        ``pixels`` minus each light's saturated samples.
    """
    arr = check_array("frames", frames, ndim=3)
    arr = arr.astype(float_dtype(arr), copy=False)
    if not 0 <= rim < 1:
        raise ValueError(f"rim must be in [0, 1); got {rim}")
    h, w = arr.shape[1:]
    extra = check_mask("mask", mask, (h, w))
    rows, cols = np.mgrid[0:h, 0:w]
    rr = np.hypot(cols - center[0], rows - center[1]) / radius
    finite = np.all(np.isfinite(arr), axis=0)
    inside = (rr < 1 - rim) & finite & extra
    if dark is None:
        top = float(np.max(arr[:, inside])) if inside.any() else 0.0
        dark = 0.01 * top
    pixels = inside & (np.max(np.where(finite, arr, 0), axis=0) > dark)
    sample_ok = np.broadcast_to(pixels, arr.shape).copy()
    if saturation is not None:
        sample_ok &= arr < saturation
    return pixels, sample_ok
