"""Surfaces from a few images: calibrated and uncalibrated photometric stereo.

The images ``I = B s`` of a Lambertian surface (``B = albedo * normal``, shape (P, 3)) under
distant lights ``s`` form a rank-3 matrix where no pixel is shadowed or saturated. With the
lights known, ``B`` follows per pixel by least squares over the valid images (calibrated).
With them unknown, a rank-3 factorisation ``I = B* S*`` gives ``B = B* A`` for an unknown
3x3 ``A``; integrability of the normal field fixes ``A`` up to a generalised bas-relief
(GBR) transform (Belhumeur, Kriegman and Yuille 1999; Yuille and Snow 1997).

Axes: x to the image's right, y up, z toward the camera; row index grows downward
(y = -row). Shadowed and saturated pixels are excluded everywhere.
"""

from __future__ import annotations

import numpy as np

from _checks import check_array, check_mask, check_normals, float_dtype


def _check_images(images, mask):
    x = check_array("images", images, ndim=3)
    if x.dtype.kind not in "fiu":
        raise ValueError(f"images must be numeric; got dtype {x.dtype}")
    if x.shape[0] < 3:
        raise ValueError(f"images must hold at least 3 images; got {x.shape[0]}")
    m = check_mask("mask", mask, x.shape[1:])
    return x, m


def valid_pixels(images, *, shadow_threshold=0.02, saturation=None):
    """Which pixels of each image are neither shadowed nor saturated.

    Parameters
    ----------
    images : ndarray of shape (n, H, W)
    shadow_threshold : float
        A pixel darker than this fraction of its brightest value over the images is
        treated as shadowed.
    saturation : float, optional
        Grey level at or above which a pixel is saturated (e.g. 255 for 8-bit images).

    Returns
    -------
    ndarray of shape (n, H, W), bool
    """
    x = np.asarray(images, dtype=float)
    peak = np.nanmax(x, axis=0, keepdims=True)
    ok = np.isfinite(x) & (x > shadow_threshold * peak) & (x > 0)
    if saturation is not None:
        ok &= x < float(saturation)
    return ok


def photometric_stereo(images, lights, mask=None, *, shadow_threshold=0.02, saturation=None):
    """Calibrated Lambertian photometric stereo with shadowed/saturated pixels excluded.

    Parameters
    ----------
    images : ndarray of shape (n, H, W)
        Linear intensities, n >= 3.
    lights : ndarray of shape (n, 3)
        Light direction times intensity for each image (x right, y up, z toward the camera).
    mask : ndarray of shape (H, W), bool, optional
    shadow_threshold, saturation : see :func:`valid_pixels`.

    Returns
    -------
    albedo : ndarray of shape (H, W)
    normals : ndarray of shape (H, W, 3)
        Unit normals; NaN outside the mask and where fewer than 3 images are valid or the
        valid lights are nearly coplanar.
    """
    x, m = _check_images(images, mask)
    n, H, W = x.shape
    s = check_array("lights", lights, shape=(n, 3), finite=True, dtype=float)
    ok = valid_pixels(x, shadow_threshold=shadow_threshold, saturation=saturation) & m
    xi = np.where(ok, x, 0.0).reshape(n, -1).astype(float)
    w = ok.reshape(n, -1).astype(float)
    # per pixel normal equations M b = r, M = sum_j w_j s_j s_j^T
    mm = np.einsum("jp,ja,jb->pab", w, s, s)
    rr = np.einsum("jp,ja->pa", xi, s)
    det = np.linalg.det(mm)
    scale = np.einsum("paa->p", mm) ** 3
    good = (w.sum(axis=0) >= 3) & (det > 1e-6 * np.maximum(scale, 1e-300)) & m.ravel()
    b = np.full((H * W, 3), np.nan)
    if good.any():
        b[good] = np.linalg.solve(mm[good], rr[good][..., None])[..., 0]
    albedo = np.linalg.norm(b, axis=1)
    normals = b / np.where(albedo > 0, albedo, np.nan)[:, None]
    dt = float_dtype(x)
    return albedo.reshape(H, W).astype(dt), normals.reshape(H, W, 3).astype(dt)


def rank3_factorisation(images, mask=None, *, shadow_threshold=0.02, saturation=None, n_iter=100):
    """Rank-3 factorisation ``I = B* S*`` with shadowed and saturated pixels as missing data.

    Missing entries are filled alternately by the current rank-3 fit and the fit is
    recomputed by SVD (an EM-style low-rank completion).

    Parameters
    ----------
    images : ndarray of shape (n, H, W)
    mask : ndarray of shape (H, W), bool, optional
    shadow_threshold, saturation : see :func:`valid_pixels`.
    n_iter : int
        Completion iterations.

    Returns
    -------
    b : ndarray of shape (H, W, 3)
        Pseudo albedo-normals ``B*`` (equal to ``B A`` for an unknown invertible 3x3 ``A``);
        NaN outside the mask.
    s : ndarray of shape (n, 3)
        Pseudo lights ``S*`` (``A^-1 s`` of the true lights).
    """
    x, m = _check_images(images, mask)
    n, H, W = x.shape
    ok = valid_pixels(x, shadow_threshold=shadow_threshold, saturation=saturation)[:, m]
    d = x[:, m].astype(float)
    filled = np.where(ok, d, 0.0)
    col_ok = ok.sum(axis=0)
    if np.sum(col_ok >= 3) < 3:
        raise ValueError("images leave fewer than 3 pixels valid in at least 3 images")
    # start from the mean of the valid values per image row
    row_mean = np.sum(filled, axis=1, keepdims=True) / np.maximum(ok.sum(axis=1, keepdims=True), 1)
    filled = np.where(ok, d, row_mean)
    for _ in range(int(n_iter)):
        u, sv, vt = np.linalg.svd(filled, full_matrices=False)
        low = (u[:, :3] * sv[:3]) @ vt[:3]
        new = np.where(ok, d, low)
        if np.linalg.norm(new - filled) <= 1e-9 * np.linalg.norm(new):
            filled = new
            break
        filled = new
    u, sv, vt = np.linalg.svd(filled, full_matrices=False)
    root = np.sqrt(sv[:3])
    s = u[:, :3] * root
    bm = vt[:3].T * root
    b = np.full((H, W, 3), np.nan)
    b[m] = bm
    return b, s


def _derivatives(f, m):
    """Central differences d/dx (columns) and d/dy (up = -rows), NaN where not both sides."""
    fx = np.full(f.shape, np.nan)
    fy = np.full(f.shape, np.nan)
    fx[:, 1:-1] = (f[:, 2:] - f[:, :-2]) / 2
    fy[1:-1, :] = -(f[2:, :] - f[:-2, :]) / 2
    return fx, fy


def integrability_transform(b, mask=None):
    """The 3x3 ``A`` that makes ``b @ A`` an integrable field, up to a GBR transform.

    Solves the linear integrability constraints of Yuille and Snow (1997) for the six
    cross products ``a3 x a1`` and ``a3 x a2`` of the columns of ``A`` (least squares over
    the pixels, by SVD), and recovers ``A`` from them; the columns are fixed up to the GBR
    family ``a1 + mu a3, a2 + nu a3, lambda a3``, which this returns with mu = nu = 0.

    Parameters
    ----------
    b : ndarray of shape (H, W, 3)
        Pseudo albedo-normals from :func:`rank3_factorisation`; NaN outside the surface.
    mask : ndarray of shape (H, W), bool, optional

    Returns
    -------
    ndarray of shape (3, 3)
        ``A``, normalised so that ``det A > 0`` and the mean normal of ``b @ A`` faces the
        camera.
    """
    b = check_array("b", b, ndim=3)
    if b.shape[2] != 3:
        raise ValueError(f"b must have shape (H, W, 3); got {b.shape}")
    m = check_mask("mask", mask, b.shape[:2]) & np.all(np.isfinite(b), axis=2)
    bb = np.where(m[..., None], b, np.nan).astype(float)
    dx = np.stack([_derivatives(bb[..., i], m)[0] for i in range(3)], axis=-1)
    dy = np.stack([_derivatives(bb[..., i], m)[1] for i in range(3)], axis=-1)
    # Integrability of z with p = -b1/b3, q = -b2/b3: dp/dy = dq/dx, i.e.
    # b3 d_y b1 - b1 d_y b3 = b3 d_x b2 - b2 d_x b3. With b_j = sum_i b*_i A_ij, each side is
    # sum_{i<k} (A_i3 A_k1 - A_k3 A_i1)(b*_i d b*_k - b*_k d b*_i): linear in the six numbers
    # u_ik = (A_i3 A_k1 - A_k3 A_i1) and v_ik = (A_i3 A_k2 - A_k3 A_i2).
    pairs = ((0, 1), (0, 2), (1, 2))
    rows = []
    for i, k in pairs:
        rows.append(bb[..., i] * dy[..., k] - bb[..., k] * dy[..., i])
    for i, k in pairs:
        rows.append(-(bb[..., i] * dx[..., k] - bb[..., k] * dx[..., i]))
    raw = np.stack(rows, axis=-1).reshape(-1, 6)
    raw = raw[np.all(np.isfinite(raw), axis=1)]
    if len(raw) < 6:
        raise ValueError("b has too few pixels with both neighbours to enforce integrability")
    norms = np.linalg.norm(raw, axis=0) + 1e-300
    _, _, vt = np.linalg.svd(raw / norms, full_matrices=False)
    sol = vt[-1] / norms  # (u_01, u_02, u_12, v_01, v_02, v_12), up to one scale
    # a3 x a1 = (u_12, -u_02, u_01) and a3 x a2 = (v_12, -v_02, v_01)
    u = np.array([sol[2], -sol[1], sol[0]])
    v = np.array([sol[5], -sol[4], sol[3]])
    a3 = np.cross(u, v)  # (a3 x a1) x (a3 x a2) = det(A) a3
    if np.linalg.norm(a3) == 0:
        raise ValueError("integrability constraints are degenerate for this b")
    a3 = a3 / np.linalg.norm(a3)  # the scale of a3 and of (u, v) are GBR/overall scales
    big_a = np.stack([np.cross(u, a3), np.cross(v, a3), a3], axis=1)
    # the mean normal faces the camera and the mean albedo-normal is positive (images
    # do not change: the lights take the inverse transform)
    n = bb[m] @ big_a
    if np.mean(n[:, 2]) < 0:
        big_a = big_a @ np.diag([1.0, 1.0, -1.0])
    return big_a


def gbr(mu=0.0, nu=0.0, lam=1.0) -> np.ndarray:
    """The generalised bas-relief transform acting on row vectors ``b`` as ``b @ G``.

    ``z -> lam z + mu x + nu y`` maps the albedo-normals as ``b' = b G`` with
    ``G = [[lam, 0, 0], [0, lam, 0], [-mu, -nu, 1]]``, up to the overall scale.

    Returns
    -------
    ndarray of shape (3, 3)
    """
    if lam == 0:
        raise ValueError("lam must be non-zero")
    return np.array([[lam, 0.0, 0.0], [0.0, lam, 0.0], [-mu, -nu, 1.0]])


def fit_gbr(b, b_ref, mask=None):
    """The GBR transform ``G`` and scale minimising ``||b G - b_ref||`` (least squares).

    Use it to resolve the GBR ambiguity against a reference (known lights, a generic face)
    or to measure how far an uncalibrated result is from the truth up to the ambiguity.

    Parameters
    ----------
    b, b_ref : ndarray of shape (H, W, 3)
    mask : ndarray of shape (H, W), bool, optional

    Returns
    -------
    g : ndarray of shape (3, 3)
        ``b @ g`` best matches ``b_ref`` (a GBR times a positive or negative scale).
    residual : float
        ``||b g - b_ref|| / ||b_ref||`` over the common pixels.
    """
    b = check_array("b", b, ndim=3)
    r = check_array("b_ref", b_ref, ndim=3)
    if b.shape != r.shape or b.shape[2] != 3:
        raise ValueError(f"b and b_ref must have one shape (H, W, 3); got {b.shape} and {r.shape}")
    m = check_mask("mask", mask, b.shape[:2])
    m = m & np.all(np.isfinite(b), axis=2) & np.all(np.isfinite(r), axis=2)
    x, y = b[m].astype(float), r[m].astype(float)
    # b G = (lam b1 - mu b3, lam b2 - nu b3, b3) times c: unknowns c*lam, c*mu, c*nu, c
    p = len(x)
    design = np.zeros((3 * p, 4))
    design[0::3, 0], design[0::3, 1] = x[:, 0], -x[:, 2]
    design[1::3, 0], design[1::3, 2] = x[:, 1], -x[:, 2]
    design[2::3, 3] = x[:, 2]
    coef, *_ = np.linalg.lstsq(design, y.reshape(-1), rcond=None)
    cl, cm, cn, c = coef
    g = np.array([[cl, 0.0, 0.0], [0.0, cl, 0.0], [-cm, -cn, c]])
    resid = np.linalg.norm(x @ g - y) / max(np.linalg.norm(y), 1e-300)
    return g, float(resid)


def uncalibrated_photometric_stereo(
    images, mask=None, *, shadow_threshold=0.02, saturation=None, n_iter=100
):
    """Albedo-normals up to a GBR transform from images under unknown distant lights.

    Rank-3 factorisation with shadowed and saturated pixels excluded
    (:func:`rank3_factorisation`), then integrability (:func:`integrability_transform`).

    Parameters
    ----------
    images : ndarray of shape (n, H, W)
        n >= 3 images of the same surface under different unknown lights.
    mask : ndarray of shape (H, W), bool, optional
    shadow_threshold, saturation : see :func:`valid_pixels`.
    n_iter : int

    Returns
    -------
    b : ndarray of shape (H, W, 3)
        ``albedo * normal`` of a surface in the GBR family of the true one (resolve with
        :func:`fit_gbr` against a reference); NaN outside the mask.
    lights : ndarray of shape (n, 3)
        The matching light vectors (``images ~ b @ lights.T`` on valid pixels).
    """
    b_star, s_star = rank3_factorisation(
        images, mask, shadow_threshold=shadow_threshold, saturation=saturation, n_iter=n_iter
    )
    big_a = integrability_transform(b_star, mask)
    b = b_star @ big_a
    lights = s_star @ np.linalg.inv(big_a).T
    return b.astype(float_dtype(images)), lights


def height_normals(height, mask=None) -> np.ndarray:
    """Unit normals of a height map by central differences (one-sided at the border).

    The normals of an integrated surface are integrable by construction; replacing the raw
    photometric-stereo normals by them removes the non-integrable part of the error (noise
    and the bias of near-frontal lights).

    Parameters
    ----------
    height : ndarray of shape (H, W)
        Height toward the camera in pixel units; NaN where there is no surface.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to keep (default: finite heights).

    Returns
    -------
    ndarray of shape (H, W, 3)
        ``(-dz/dx, -dz/dy, 1)`` normalised, x right, y up (``dz/dy = -dz/drow``), z toward
        the camera; NaN outside the mask and where a difference is undefined.
    """
    h = check_array("height", height, ndim=2)
    if h.dtype.kind not in "fiu":
        raise ValueError(f"height must be numeric; got dtype {h.dtype}")
    h = h.astype(float)
    m = check_mask("mask", mask, h.shape) & np.isfinite(h)
    if min(h.shape) < 2:
        raise ValueError(f"height must be at least 2 x 2; got {h.shape}")
    h = np.where(m, h, np.nan)
    d_row, d_col = np.gradient(h)
    n = np.stack([-d_col, d_row, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[~m] = np.nan
    return n.astype(float_dtype(height))


def fit_albedo(images, lights, normals, mask=None, *, shadow_threshold=0.02, saturation=None):
    """Least-squares albedo of known normals from images under known lights.

    ``albedo = sum_k I_k (n . s_k) / sum_k (n . s_k)^2`` over the images where the pixel is
    valid (:func:`valid_pixels`) and lit (``n . s_k > 0``).

    Parameters
    ----------
    images : ndarray of shape (n, H, W)
    lights : ndarray of shape (n, 3)
        Light direction times intensity, x right, y up, z toward the camera.
    normals : ndarray of shape (H, W, 3)
        Unit normals; NaN where there is none.
    mask : ndarray of shape (H, W), bool, optional
    shadow_threshold, saturation : see :func:`valid_pixels`.

    Returns
    -------
    ndarray of shape (H, W)
        NaN where no image is valid and lit, or outside the mask.
    """
    x, m = _check_images(images, mask)
    n = x.shape[0]
    s = check_array("lights", lights, shape=(n, 3), finite=True, dtype=float)
    nrm = check_normals("normals", normals)
    if nrm.shape[:2] != x.shape[1:]:
        raise ValueError(f"normals must have shape {x.shape[1:] + (3,)}; got {nrm.shape}")
    shade = np.einsum("hwa,ka->khw", nrm.astype(float), s)
    ok = valid_pixels(x, shadow_threshold=shadow_threshold, saturation=saturation)
    ok &= m & (shade > 0) & np.isfinite(shade)
    num = np.sum(np.where(ok, x * shade, 0.0), axis=0)
    den = np.sum(np.where(ok, shade * shade, 0.0), axis=0)
    albedo = np.full(x.shape[1:], np.nan)
    np.divide(num, den, out=albedo, where=den > 0)
    return albedo.astype(float_dtype(x))
