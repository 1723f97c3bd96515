"""Cast shadows over a height map toward a distant light, and point-light renders.

Axes: x to the image's right, y up, z toward the camera; row index grows downward, so
y = -row. Heights are in pixel units (the integrator's output), toward the camera.

A pixel is in a cast shadow when the ray from its surface point toward the light passes
below the surface somewhere: the tracer marches along the ray one pixel per step in the
image plane and compares the bilinearly interpolated height with the ray's height.
"""

from __future__ import annotations

import numba
import numpy as np

from _checks import (
    check_array,
    check_mask,
    check_normals,
    check_option,
    check_same_shape,
    float_dtype,
)

_LOW = -1e30  # height where there is no surface (outside the mask): never an occluder


def _check_light(light) -> np.ndarray:
    s = check_array("light", light, shape=(3,), finite=True, dtype=float)
    norm = float(np.linalg.norm(s))
    if norm == 0:
        raise ValueError("light must be a non-zero 3-vector; got (0, 0, 0)")
    return s / norm


def _prepare_height(height, mask, height_scale):
    h = check_array("height", height, ndim=2).astype(float)
    if h.dtype.kind != "f":
        raise ValueError(f"height must be numeric; got dtype {h.dtype}")
    m = check_mask("mask", mask, h.shape) & np.isfinite(h)
    if not np.all(np.isfinite(h[m])):
        raise ValueError("height holds infinite values")
    if not (np.isfinite(height_scale) and height_scale > 0):
        raise ValueError(f"height_scale must be a positive number; got {height_scale!r}")
    filled = np.where(m, h * float(height_scale), _LOW)
    return filled, m


def _steps(s):
    m = max(abs(s[0]), abs(s[1]))
    if m < 1e-9:
        return None
    return s[0] / m, -s[1] / m, s[2] / m  # per step: columns, rows, height


def _bilinear(h, rows, cols):
    H, W = h.shape
    r0 = np.floor(rows).astype(np.intp)
    c0 = np.floor(cols).astype(np.intp)
    fr = rows - r0
    fc = cols - c0
    r1 = np.minimum(r0 + 1, H - 1)
    c1 = np.minimum(c0 + 1, W - 1)
    top = h[r0, c0] * (1 - fc) + h[r0, c1] * fc
    bottom = h[r1, c0] * (1 - fc) + h[r1, c1] * fc
    return top * (1 - fr) + bottom * fr


def _cast_numpy(h, m, s, tolerance):
    H, W = h.shape
    out = np.zeros((H, W), dtype=bool)
    step = _steps(s)
    if step is None:
        return out
    dc, dr, dz = step
    rows, cols = np.nonzero(m)
    z0 = h[rows, cols]
    shadow = np.zeros(rows.size, dtype=bool)
    active = np.ones(rows.size, dtype=bool)
    k = 0
    while active.any():
        k += 1
        idx = np.flatnonzero(active)
        rr = rows[idx] + k * dr
        cc = cols[idx] + k * dc
        inside = (rr >= 0) & (rr <= H - 1) & (cc >= 0) & (cc <= W - 1)
        active[idx[~inside]] = False
        idx, rr, cc = idx[inside], rr[inside], cc[inside]
        if idx.size == 0:
            break
        ray = z0[idx] + k * dz
        hit = _bilinear(h, rr, cc) > ray + tolerance
        shadow[idx[hit]] = True
        active[idx[hit]] = False
    out[rows, cols] = shadow
    return out


_numba_kernel = None


def _get_numba_kernel():
    global _numba_kernel
    if _numba_kernel is None:

        @numba.njit(cache=False)
        def kernel(h, m, dc, dr, dz, tolerance, out):
            H, W = h.shape
            for r in range(H):
                for c in range(W):
                    if not m[r, c]:
                        continue
                    z0 = h[r, c]
                    k = 1
                    while True:
                        rr = r + k * dr
                        cc = c + k * dc
                        if rr < 0 or rr > H - 1 or cc < 0 or cc > W - 1:
                            break
                        r0 = int(np.floor(rr))
                        c0 = int(np.floor(cc))
                        fr = rr - r0
                        fc = cc - c0
                        r1 = min(r0 + 1, H - 1)
                        c1 = min(c0 + 1, W - 1)
                        top = h[r0, c0] * (1 - fc) + h[r0, c1] * fc
                        bottom = h[r1, c0] * (1 - fc) + h[r1, c1] * fc
                        if top * (1 - fr) + bottom * fr > z0 + k * dz + tolerance:
                            out[r, c] = True
                            break
                        k += 1

        _numba_kernel = kernel
    return _numba_kernel


def cast_shadows(height, light, mask=None, *, height_scale=1.0, tolerance=0.05, method="numpy"):
    """Pixels in a cast shadow toward a distant light, traced over a height map.

    Parameters
    ----------
    height : ndarray of shape (H, W)
        Height toward the camera in pixel units; NaN where there is no surface.
    light : array_like of shape (3,)
        Direction toward the light (x right, y up, z toward the camera); normalised here.
    mask : ndarray of shape (H, W), bool, optional
        Pixels with a surface (default: the finite heights). Only they cast or receive shadows.
    height_scale : float
        Factor applied to the heights before tracing (a flatter surface for < 1).
    tolerance : float
        Height margin (pixel units, after scaling) by which the surface must rise above the
        ray to count as an occluder; absorbs interpolation error on smooth surfaces.
    method : {"numpy", "numba"}
        Vectorised numpy reference or a numba loop compiled on first use (same result).

    Returns
    -------
    ndarray of shape (H, W), bool
        True where the pixel's ray toward the light passes below the surface. Attached
        shadows (normal facing away) are not included unless the ray enters the surface;
        False outside the mask.
    """
    check_option("method", method, ("numpy", "numba"))
    s = _check_light(light)
    h, m = _prepare_height(height, mask, height_scale)
    if not (np.isfinite(tolerance) and tolerance >= 0):
        raise ValueError(f"tolerance must be a non-negative number; got {tolerance!r}")
    if method == "numpy":
        return _cast_numpy(h, m, s, float(tolerance))
    step = _steps(s)
    out = np.zeros(h.shape, dtype=bool)
    if step is None:
        return out
    _get_numba_kernel()(h, m, float(step[0]), float(step[1]), float(step[2]), float(tolerance), out)
    return out


def render_point_light(
    albedo,
    normals,
    light,
    height=None,
    mask=None,
    *,
    shadows="cast",
    height_scale=1.0,
    intensity=1.0,
    ambient=0.0,
):
    """Lambertian image of a surface under one distant light, with attached and cast shadows.

    ``x = intensity * albedo * max(n . s, 0) * visible + ambient * albedo``.

    Parameters
    ----------
    albedo : ndarray of shape (H, W)
    normals : ndarray of shape (H, W, 3)
        Unit normals, x right, y up, z toward the camera; NaN where there is no surface.
    light : array_like of shape (3,)
        Direction toward the light (normalised here).
    height : ndarray of shape (H, W), optional
        Height in pixel units; needed for ``shadows="cast"``.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to render (default: finite normals and albedo).
    shadows : {"cast", "attached"}
        Trace cast shadows over the height, or only clamp negative shading.
    height_scale : float
        Height factor for the shadow test (see :func:`cast_shadows`).
    intensity, ambient : float
        Light strength and a uniform ambient term (times the albedo).

    Returns
    -------
    ndarray of shape (H, W)
        The image; NaN outside the mask.
    """
    b, m = _albedo_normals(albedo, normals, mask)
    check_option("shadows", shadows, ("cast", "attached"))
    s = _check_light(light)
    shade = np.maximum(b @ s, 0.0) * float(intensity)
    if shadows == "cast":
        if height is None:
            raise ValueError('height is required for shadows="cast"')
        hh = check_array("height", height, ndim=2)
        check_same_shape(height=hh, albedo=m)
        shade = np.where(cast_shadows(hh, s, m, height_scale=height_scale), 0.0, shade)
    rho = np.linalg.norm(b, axis=-1)
    img = shade + float(ambient) * rho
    return np.where(m, img, np.nan).astype(float_dtype(albedo, normals), copy=False)


def _albedo_normals(albedo, normals, mask):
    """B = albedo * normal of shape (H, W, 3), zero outside the valid mask, and the mask."""
    n = check_normals("normals", normals)
    a = check_array("albedo", albedo, ndim=2)
    check_same_shape(albedo=a, normals=n[..., 0])
    m = check_mask("mask", mask, a.shape)
    m = m & np.all(np.isfinite(n), axis=-1) & np.isfinite(a)
    b = np.where(m[..., None], n * a[..., None], 0.0).astype(float)
    return b, m
