"""Lambertian baselines: Woodham least squares and the PHOTOFACE 2010 4-light/3-light method.

Axis convention: x to the image's right, y up, z toward the camera; the row index grows
downward, so y = -row.
"""

from __future__ import annotations

import numpy as np

from _checks import check_array, check_mask, float_dtype


def _check_lights(frames, light_directions, light_intensities):
    arr = check_array("frames", frames, ndim=3)
    m = arr.shape[0]
    if m < 3:
        raise ValueError(f"frames must have shape (n_lights >= 3, H, W); got {arr.shape}")
    lights = check_array(
        "light_directions", light_directions, shape=(m, 3), finite=True, dtype=np.float64
    )
    if light_intensities is not None:
        inten = check_array(
            "light_intensities", light_intensities, shape=(m,), finite=True, dtype=np.float64
        )
        if np.any(inten <= 0):
            raise ValueError("light_intensities must be positive")
        lights = lights * inten[:, None]
    return arr, lights


def woodham_normals(frames, light_directions, light_intensities=None, *, mask=None):
    """Lambertian least-squares normals and albedo (Woodham 1980).

    Solves ``S = rho * L n`` for ``g = rho n`` at every pixel with one
    ``(H*W, m) x (m, 3)`` product by the pseudo-inverse of the light matrix.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Linear intensities, dark frame subtracted.
    light_directions : ndarray of shape (n_lights, 3)
        Unit vectors toward the lights (x right, y up, z toward the camera).
    light_intensities : ndarray of shape (n_lights,), optional
        Relative light intensities.
    mask : ndarray of shape (H, W), optional
        Pixels to solve; others are NaN.

    Returns
    -------
    normals : ndarray of shape (H, W, 3)
        Unit normals, NaN where the solution is zero or outside ``mask``.
    albedo : ndarray of shape (H, W)
    """
    arr, lights = _check_lights(frames, light_directions, light_intensities)
    m, h, w = arr.shape
    dtype = float_dtype(arr)
    pinv = np.linalg.pinv(lights).astype(dtype)  # (3, m)
    flat = arr.reshape(m, h * w).astype(dtype, copy=False)
    g = (pinv @ flat).T.reshape(h, w, 3)
    return _normalise(g, mask, dtype)


def _normalise(g, mask, dtype):
    h, w = g.shape[:2]
    albedo = np.sqrt(np.einsum("hwk,hwk->hw", g, g))
    with np.errstate(invalid="ignore", divide="ignore"):
        normals = g / albedo[..., None]
    bad = ~(albedo > 0)
    if mask is not None:
        bad |= ~check_mask("mask", mask, (h, w))
    normals[bad] = np.nan
    albedo = albedo.astype(dtype, copy=False)
    albedo[bad] = np.nan
    return normals.astype(dtype, copy=False), albedo


def photoface_normals(frames, light_directions, light_intensities=None, *, mask=None):
    """The PHOTOFACE 2010 analytic method: 4-light normal with a 3-light shadow check.

    At each pixel the all-light least-squares normal ``n4`` is computed, and the
    least-squares normal ``n3`` without the pixel's darkest image (an exact 3-light
    solve for a 4-light rig). ``n3`` is kept where ``n4`` makes an obtuse angle with
    the excluded light (``n4 . l < 0``: that light cannot reach the point, so its image
    is shadow, not shading); ``n4`` elsewhere.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
    light_directions : ndarray of shape (n_lights, 3)
    light_intensities : ndarray of shape (n_lights,), optional
    mask : ndarray of shape (H, W), optional

    Returns
    -------
    normals : ndarray of shape (H, W, 3)
    albedo : ndarray of shape (H, W)
    used_three : ndarray of shape (H, W) of bool
        Pixels where the 3-light normal was kept.
    """
    arr, lights = _check_lights(frames, light_directions, light_intensities)
    m, h, w = arr.shape
    if m < 4:
        raise ValueError(f"frames must have at least 4 lights for PHOTOFACE; got {m}")
    dtype = float_dtype(arr)
    flat = arr.reshape(m, h * w).astype(dtype, copy=False)
    g4 = np.linalg.pinv(lights).astype(dtype) @ flat  # (3, P)
    scaled = flat / np.sqrt(np.sum(lights**2, axis=1)).astype(dtype)[:, None]
    darkest = np.argmin(scaled, axis=0)
    g3 = np.empty_like(g4)
    for k in range(m):
        rest = [i for i in range(m) if i != k]
        sel = darkest == k
        if sel.any():
            g3[:, sel] = np.linalg.pinv(lights[rest]).astype(dtype) @ flat[rest][:, sel]
    excluded = lights[darkest].T.astype(dtype)  # (3, P)
    use3 = np.sum(g4 * excluded, axis=0) < 0
    g = np.where(use3[None, :], g3, g4).T.reshape(h, w, 3)
    normals, albedo = _normalise(g, mask, dtype)
    return normals, albedo, use3.reshape(h, w)


def sphere_light_directions(frames, normals, *, mask=None, dark=None):
    """Estimate light directions and intensities from a Lambertian-ish sphere.

    Fits ``I_i = n . v_i`` by least squares over each light's lit pixels (above ``dark``,
    default 5 % of the light's brightest pixel), so the attached shadow does not bias it.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
    normals : ndarray of shape (H, W, 3)
        The sphere's normals (NaN outside), e.g. from :func:`sphere_normals`.
    mask : ndarray of shape (H, W), optional

    Returns
    -------
    directions : ndarray of shape (n_lights, 3)
        Unit vectors toward the lights.
    intensities : ndarray of shape (n_lights,)
        ``|v_i|`` (in units of the sphere's albedo times intensity).
    """
    arr = check_array("frames", frames, ndim=3)
    nm = check_array("normals", normals, shape=(arr.shape[1], arr.shape[2], 3))
    region = check_mask("mask", mask, arr.shape[1:]) & np.all(np.isfinite(nm), axis=2)
    n = nm[region].astype(np.float64)
    dirs = np.zeros((arr.shape[0], 3))
    inten = np.zeros(arr.shape[0])
    for i in range(arr.shape[0]):
        v = arr[i][region].astype(np.float64)
        thr = 0.05 * np.max(v) if dark is None else float(dark)
        lit = v > thr
        if lit.sum() < 3:
            raise ValueError(f"light {i} lights fewer than 3 sphere pixels")
        sol, *_ = np.linalg.lstsq(n[lit], v[lit], rcond=None)
        inten[i] = np.linalg.norm(sol)
        dirs[i] = sol / inten[i]
    return dirs, inten
