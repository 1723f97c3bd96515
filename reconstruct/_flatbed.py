"""Normals of nearly flat objects from four turned flatbed scans; curvature; integrability.

The model (Pan and Skala, "Normal map acquisition of nearly flat objects using a flatbed
scanner"): the scanner's lamp is a long linear source parallel to the scan line at the
angle ``alpha`` to the platen. Along an infinitely long line the cosine law integrates to
a single directional light in the plane perpendicular to the lamp,
``l = (cos(alpha) cos(phi), cos(alpha) sin(phi), sin(alpha))`` (``phi``, the lamp's
azimuth in the scan), so a Lambertian pixel of height ``z(x, y)`` with slopes
``p = dz/dx``, ``q = dz/dy`` reads

    I_k = c (-p l_k,x - q l_k,y + l_k,z),        c = rho / sqrt(1 + p^2 + q^2),

where ``l_k`` is the lamp seen from the object in scan k (the lamp turned back by the
clamp's turn ``theta_k``). Four scans give four equations linear in ``(c p, c q, c)``;
their least-squares solution gives the slopes up to the scanner constant ``tan(alpha)``
(which is why ``alpha`` must be given), the unit normal and the albedo ``rho`` (up to the
lamp's brightness), and the residual of the fit says where the model does not hold
(shadows, highlights, misregistration).

Axis convention: x to the image's right, y up, z toward the scanner's sensor; the row
index grows downward, so y = -row. Derivatives are per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from _checks import check_array, check_mask, check_normals, check_option, float_dtype

__all__ = [
    "FlatbedNormals",
    "estimate_light_azimuth",
    "flatbed_lights",
    "flatbed_normals",
    "integrability",
    "mean_curvature",
]


@dataclass(frozen=True)
class FlatbedNormals:
    """The least-squares solution of the flatbed model per pixel.

    Attributes
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the sensor); NaN where there is no value.
    albedo : ndarray of shape (H, W)
        Reflectance times the lamp's brightness (intensity units); NaN where no value.
    residual : ndarray of shape (H, W)
        RMS over the four scans of the least-squares residual (intensity units).
    slopes : ndarray of shape (H, W, 2)
        Height slopes (dz/dx, dz/dy) per pixel, with y up.
    lights : ndarray of shape (n_scans, 3)
        Unit lamp directions in the first scan's frame used by the fit.
    dropped : ndarray of shape (H, W)
        int8: the scan left out as in attached shadow at each pixel, or -1 (none).
    """

    normals: np.ndarray
    albedo: np.ndarray
    residual: np.ndarray
    slopes: np.ndarray
    lights: np.ndarray
    dropped: np.ndarray


def flatbed_lights(
    rotations_deg=(0.0, 90.0, 180.0, 270.0), *, alpha_deg=45.0, light_azimuth_deg=90.0
):
    """The lamp's direction seen from the object in each scan.

    Parameters
    ----------
    rotations_deg : array_like of shape (n_scans,)
        Counterclockwise turn (x right, y up, degrees) of the object from the first scan to
        each scan, as :func:`capture.register_scans` reports it.
    alpha_deg : float
        The lamp's elevation above the platen (degrees, in (0, 90)).
    light_azimuth_deg : float
        The lamp's azimuth in the scan (x right, y up; 90 means the light comes from the
        top of the image).

    Returns
    -------
    lights : ndarray of shape (n_scans, 3)
        Unit vectors; scan k's lamp is the fixed lamp turned by ``-rotations_deg[k]``.
    """
    theta = np.deg2rad(
        check_array("rotations_deg", rotations_deg, ndim=1, finite=True, dtype=float)
    )
    if not 0.0 < float(alpha_deg) < 90.0:
        raise ValueError(f"alpha_deg must be in (0, 90); got {alpha_deg}")
    a = np.deg2rad(float(alpha_deg))
    phi = np.deg2rad(float(light_azimuth_deg)) - theta
    return np.stack(
        [np.cos(a) * np.cos(phi), np.cos(a) * np.sin(phi), np.full(theta.shape, np.sin(a))], axis=1
    )


def _solve_pixels(flat, mask, L, P, Pd, drop, nrm, rho, slopes, res, dropped):
    """Per-pixel solve in one pass (compiled by numba; also plain Python for reference).

    ``flat`` (n, N) intensities, ``L`` (n, 3) lamps, ``P`` (3, n) their pseudo-inverse,
    ``Pd`` (n, 3, n) the pseudo-inverses without scan k (column k zero). Writes the
    normals (N, 3), albedo (N,), slopes (N, 2), residual (N,) and dropped scan (N,).
    """
    n, N = flat.shape
    nan = np.nan
    for i in range(N):
        nrm[i, 0] = nan
        nrm[i, 1] = nan
        nrm[i, 2] = nan
        rho[i] = nan
        slopes[i, 0] = nan
        slopes[i, 1] = nan
        res[i] = nan
        dropped[i] = -1
        if not mask[i]:
            continue
        ok = True
        kmin = 0
        for k in range(n):
            v = flat[k, i]
            if not np.isfinite(v):
                ok = False
                break
            if v < flat[kmin, i]:
                kmin = k
        if not ok:
            continue
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for k in range(n):
            v = flat[k, i]
            g0 += P[0, k] * v
            g1 += P[1, k] * v
            g2 += P[2, k] * v
        drop_k = -1
        if drop:
            h0 = 0.0
            h1 = 0.0
            h2 = 0.0
            for k in range(n):
                v = flat[k, i]
                h0 += Pd[kmin, 0, k] * v
                h1 += Pd[kmin, 1, k] * v
                h2 += Pd[kmin, 2, k] * v
            if L[kmin, 0] * h0 + L[kmin, 1] * h1 + L[kmin, 2] * h2 < 0.0:
                g0, g1, g2 = h0, h1, h2
                drop_k = kmin
        acc = 0.0
        for k in range(n):
            pred = L[k, 0] * g0 + L[k, 1] * g1 + L[k, 2] * g2
            if pred < 0.0:
                pred = 0.0
            d = pred - flat[k, i]
            acc += d * d
        res[i] = np.sqrt(acc / n)
        r = np.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
        if not (g2 > 0.0 and r > 0.0):
            continue
        nrm[i, 0] = g0 / r
        nrm[i, 1] = g1 / r
        nrm[i, 2] = g2 / r
        rho[i] = r
        slopes[i, 0] = -g0 / g2
        slopes[i, 1] = -g1 / g2
        dropped[i] = drop_k


_COMPILED = {}


def _compiled_solver():
    """The numba-compiled :func:`_solve_pixels` (compiled on first use, cached on disk)."""
    if "solve" not in _COMPILED:
        _COMPILED["solve"] = numba.njit(cache=True, nogil=True)(_solve_pixels)
    return _COMPILED["solve"]


def flatbed_normals(
    scans,
    rotations_deg=(0.0, 90.0, 180.0, 270.0),
    *,
    alpha_deg: float = 45.0,
    light_azimuth_deg: float = 90.0,
    mask=None,
    shadows: str = "drop",
    implementation: str = "auto",
) -> FlatbedNormals:
    """Per-pixel least-squares normals from registered, turned flatbed scans.

    Parameters
    ----------
    scans : ndarray of shape (n_scans, H, W)
        Intensities registered onto the first scan (n_scans >= 3; four in the method).
        NaN marks pixels a scan does not cover.
    rotations_deg : array_like of shape (n_scans,)
        Counterclockwise turn of the object from the first scan to each scan (x right,
        y up, degrees). Use the measured turns, not the nominal ones.
    alpha_deg : float
        The lamp's elevation above the platen (degrees). The slopes scale with
        ``tan(alpha)``; the intensities alone cannot tell it.
    light_azimuth_deg : float
        The lamp's azimuth in the scan (degrees; 90: light from the top of the image).
    mask : ndarray of shape (H, W), optional
        Pixels to solve; the rest are NaN.
    shadows : {"drop", "none"}
        ``"drop"`` (with four or more scans): where the normal solved from all scans but
        the darkest faces away from the darkest scan's lamp, that scan is in attached
        shadow (it reads 0, not a negative cosine) and is left out; the normal comes from
        the others. ``"none"``: plain least squares over all scans (the paper's eq. 4).
    implementation : {"auto", "numba", "numpy"}
        One compiled pass per pixel (numba; "auto") or the numpy
        reference; both give the same result.

    Returns
    -------
    FlatbedNormals
        Pixels whose scans are not all finite, whose fitted normal faces away from the
        sensor, or whose albedo is not positive are NaN. The residual is the RMS over all
        scans of ``max(0, l_k . g) - I_k`` (the clamped model, so a dropped scan counts).
    """
    I, lights = _checked_scans(scans, rotations_deg, alpha_deg, light_azimuth_deg)
    n, H, W = I.shape
    m = check_mask("mask", mask, (H, W))
    dt = float_dtype(I)
    I = I.astype(dt, copy=False)
    check_option("shadows", shadows, ("drop", "none"))
    drop = shadows == "drop" and n >= 4
    if _use_numba(implementation):
        return _flatbed_numba(I, m, lights, drop, dt)
    return _flatbed_numpy(I, m, lights, drop, dt)


def _checked_scans(scans, rotations_deg, alpha_deg, light_azimuth_deg):
    """The scans of :func:`flatbed_normals`, checked, and their lamp directions."""
    I = check_array("scans", scans, ndim=3)
    if I.dtype.kind not in "fiu":
        raise ValueError(f"scans must be numeric; got dtype {I.dtype}")
    n = I.shape[0]
    lights = flatbed_lights(rotations_deg, alpha_deg=alpha_deg, light_azimuth_deg=light_azimuth_deg)
    if lights.shape[0] != n:
        raise ValueError(f"rotations_deg must have one angle per scan ({n}); got {lights.shape[0]}")
    if n < 3:
        raise ValueError(f"scans must hold at least 3 images; got {n}")
    sv = np.linalg.svd(lights, compute_uv=False)
    if sv[-1] < 1e-3 * sv[0]:
        raise ValueError(
            f"the turns {list(np.round(np.asarray(rotations_deg, float), 1))} do not light the "
            "object from enough directions (the lamp directions are nearly coplanar)"
        )
    return I, lights


def _flatbed_numpy(I, m, lights, drop, dt) -> FlatbedNormals:
    """The numpy reference of :func:`flatbed_normals` (same result as the compiled pass)."""
    n, H, W = I.shape
    L = lights.astype(dt)
    flat = I.reshape(n, -1)
    g = np.linalg.pinv(lights).astype(dt) @ flat  # (3, H*W): rho * n; NaN where a scan is NaN
    dropped = np.full(H * W, -1, dtype=np.int8)
    if drop:
        darkest = np.argmin(np.where(np.isfinite(flat), flat, np.inf), axis=0)
        for k in range(n):
            idx = np.flatnonzero(darkest == k)
            if idx.size == 0:
                continue
            g_k = _drop_pinv(lights, k)[:, [j for j in range(n) if j != k]].astype(dt)
            g_k = g_k @ flat[[j for j in range(n) if j != k]][:, idx]
            shadowed = (L[k] @ g_k) < 0  # the others say: this scan's lamp is behind
            g[:, idx[shadowed]] = g_k[:, shadowed]
            dropped[idx[shadowed]] = k
    r = L @ g
    np.maximum(r, 0, out=r)
    r -= flat
    r *= r
    res = np.sqrt(r.mean(axis=0))
    del r
    rho = np.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    with np.errstate(invalid="ignore", divide="ignore"):
        good = m.ravel() & (g[2] > 0) & (rho > 0)  # False where NaN
        inv = np.where(good, 1.0 / rho, np.nan).astype(dt, copy=False)
        nrm = np.empty((H * W, 3), dtype=dt)
        for c in range(3):
            np.multiply(g[c], inv, out=nrm[:, c])
        inv_z = np.where(good, -1.0 / g[2], np.nan).astype(dt, copy=False)
        slopes = np.empty((H * W, 2), dtype=dt)
        np.multiply(g[0], inv_z, out=slopes[:, 0])
        np.multiply(g[1], inv_z, out=slopes[:, 1])
    rho = np.where(good, rho, np.nan)
    res = np.where(m.ravel(), res, np.nan)
    return FlatbedNormals(
        normals=nrm.reshape(H, W, 3),
        albedo=rho.reshape(H, W),
        residual=res.reshape(H, W),
        slopes=slopes.reshape(H, W, 2),
        lights=lights,
        dropped=np.where(good, dropped, -1).astype(np.int8).reshape(H, W),
    )


def estimate_light_azimuth(
    scans,
    rotations_deg=(0.0, 90.0, 180.0, 270.0),
    *,
    alpha_deg: float = 45.0,
    mask=None,
    step_deg=5.0,
) -> tuple[float, np.ndarray]:
    """Estimate the lamp's azimuth (modulo 180 degrees) from the integrability of the normals.

    A wrong azimuth turns every recovered gradient by the error, and a turned gradient
    field is no longer the gradient of a surface (unless the surface is symmetric about
    every axis); half a turn only negates it (the relief inverts), which the intensities
    cannot tell. The azimuth minimising the mean absolute curl (:func:`integrability`)
    is searched on a grid of ``step_deg`` in [0, 180) and refined by a parabola.

    Parameters
    ----------
    scans : ndarray of shape (n_scans, H, W)
        Registered scans, as for :func:`flatbed_normals` (reduced copies are enough).
    rotations_deg : array_like of shape (n_scans,)
        The turns of the object (degrees).
    alpha_deg : float
        The lamp's elevation (degrees).
    mask : ndarray of shape (H, W), optional
        Pixels to use.
    step_deg : float
        Grid step of the search (degrees).

    Returns
    -------
    azimuth_deg : float
        In [0, 180): the lamp's azimuth is this or this + 180.
    curve : ndarray of shape (n_steps, 2)
        The searched azimuths and their mean absolute curl.
    """
    if not 0.0 < step_deg <= 45.0:
        raise ValueError(f"step_deg must be in (0, 45]; got {step_deg}")
    grid = np.arange(0.0, 180.0, float(step_deg))

    def energy(az):
        fit = flatbed_normals(
            scans, rotations_deg, alpha_deg=alpha_deg, light_azimuth_deg=az, mask=mask
        )
        c = np.abs(integrability(fit.normals))
        c = c[np.isfinite(c)]
        if c.size == 0:
            raise ValueError("no pixel has the neighbours needed for the integrability")
        return float(c.mean())

    values = np.array([energy(a) for a in grid])
    i = int(np.argmin(values))
    lo, mid, hi = values[(i - 1) % grid.size], values[i], values[(i + 1) % grid.size]
    denom = lo - 2.0 * mid + hi
    shift = 0.5 * (lo - hi) / denom if denom > 0 else 0.0
    best = (grid[i] + float(np.clip(shift, -1.0, 1.0)) * step_deg) % 180.0
    return float(best), np.stack([grid, values], axis=1)


def _drop_pinv(lights: np.ndarray, k: int) -> np.ndarray:
    """Pseudo-inverse (3, n) of the lamps without scan k (its column zero)."""
    n = lights.shape[0]
    keep = [j for j in range(n) if j != k]
    out = np.zeros((3, n))
    out[:, keep] = np.linalg.pinv(lights[keep])
    return out


def _flatbed_numba(I, m, lights, drop, dt) -> FlatbedNormals:
    n, H, W = I.shape
    N = H * W
    flat = np.ascontiguousarray(I.reshape(n, N))
    P = np.linalg.pinv(lights)
    Pd = np.stack([_drop_pinv(lights, k) for k in range(n)])
    nrm = np.empty((N, 3), dtype=dt)
    rho = np.empty(N, dtype=dt)
    slopes = np.empty((N, 2), dtype=dt)
    res = np.empty(N, dtype=dt)
    dropped = np.empty(N, dtype=np.int8)
    _compiled_solver()(
        flat,
        np.ascontiguousarray(m.ravel()),
        lights,
        P,
        Pd,
        bool(drop),
        nrm,
        rho,
        slopes,
        res,
        dropped,
    )
    return FlatbedNormals(
        normals=nrm.reshape(H, W, 3),
        albedo=rho.reshape(H, W),
        residual=res.reshape(H, W),
        slopes=slopes.reshape(H, W, 2),
        lights=lights,
        dropped=dropped.reshape(H, W),
    )


# ---------------------------------------------------------------------------------------
# Differential geometry of the normal field


def _slopes(normals, mask):
    nrm = check_normals("normals", normals)
    H, W, _ = nrm.shape
    m = check_mask("mask", mask, (H, W))
    nz = nrm[..., 2]
    ok = m & np.all(np.isfinite(nrm), axis=-1) & (nz > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        p = np.where(ok, -nrm[..., 0] / nz, np.nan)
        q = np.where(ok, -nrm[..., 1] / nz, np.nan)
    return p, q


def _d_dx(f):
    """Centred difference along x (columns); NaN where a neighbour is missing."""
    out = np.full_like(f, np.nan)
    out[:, 1:-1] = 0.5 * (f[:, 2:] - f[:, :-2])
    return out


def _d_dy(f):
    """Centred difference along y = -row; NaN where a neighbour is missing."""
    out = np.full_like(f, np.nan)
    out[1:-1, :] = -0.5 * (f[2:, :] - f[:-2, :])
    return out


def _curvature_pixels(p, q, curv, curl):
    """Mean curvature and curl from slope maps in one pass (numba-compiled; see below).

    Same formulas as the numpy reference in :func:`mean_curvature` and
    :func:`integrability`; NaN where a centred difference lacks a neighbour.
    """
    H, W = p.shape
    for i in range(H):
        for j in range(W):
            curv[i, j] = np.nan
            curl[i, j] = np.nan
    for i in range(1, H - 1):
        for j in range(1, W - 1):
            pc = p[i, j]
            qc = q[i, j]
            zxx = 0.5 * (p[i, j + 1] - p[i, j - 1])
            qx = 0.5 * (q[i, j + 1] - q[i, j - 1])
            py = -0.5 * (p[i + 1, j] - p[i - 1, j])
            zyy = -0.5 * (q[i + 1, j] - q[i - 1, j])
            zxy = 0.5 * (py + qx)
            E = 1.0 + pc * pc
            F = pc * qc
            G = 1.0 + qc * qc
            w = np.sqrt(1.0 + pc * pc + qc * qc)
            curv[i, j] = -(E * zyy - 2.0 * F * zxy + G * zxx) / (w * 2.0 * (E * G - F * F))
            curl[i, j] = py - qx


def _compiled_curvature():
    if "curvature" not in _COMPILED:
        _COMPILED["curvature"] = numba.njit(cache=True, nogil=True)(_curvature_pixels)
    return _COMPILED["curvature"]


def _use_numba(implementation: str) -> bool:
    check_option("implementation", implementation, ("auto", "numba", "numpy"))
    return implementation in ("auto", "numba")


def _curvature_numba(normals, mask):
    p, q = _slopes(normals, mask)
    curv = np.empty_like(p)
    curl = np.empty_like(p)
    _compiled_curvature()(p, q, curv, curl)
    return curv, curl


def mean_curvature(normals, mask=None, *, implementation: str = "auto") -> np.ndarray:
    """Mean curvature of the surface whose normals are given, per pixel.

    The slopes ``p = -n_x / n_z``, ``q = -n_y / n_z`` give the first fundamental form
    ``E = 1 + p^2``, ``F = p q``, ``G = 1 + q^2``; their centred differences give the
    second, ``(L, M, N) = (z_xx, z_xy, z_yy) / sqrt(1 + p^2 + q^2)`` with ``z_xy`` the mean
    of the two mixed partials, and ``H = (E N - 2 F M + G L) / (2 (E G - F^2))``, signed so
    that a bump toward the sensor is positive (a sphere of radius R seen from outside has
    H = 1/R) and a dimple negative.

    Parameters
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the sensor); NaN where there is no value.
    mask : ndarray of shape (H, W), optional
        Pixels to use.
    implementation : {"auto", "numba", "numpy"}
        One compiled pass (numba; "auto") or the numpy reference.

    Returns
    -------
    curvature : ndarray of shape (H, W)
        Mean curvature in 1/pixel; NaN where a centred difference lacks a neighbour.
    """
    if _use_numba(implementation):
        return _curvature_numba(normals, mask)[0]
    p, q = _slopes(normals, mask)
    zxx = _d_dx(p)
    zyy = _d_dy(q)
    zxy = 0.5 * (_d_dy(p) + _d_dx(q))
    E = 1.0 + p * p
    F = p * q
    G = 1.0 + q * q
    w = np.sqrt(1.0 + p * p + q * q)
    L, M, N = zxx / w, zxy / w, zyy / w
    # with z toward the sensor, the graph's upward normal gives H < 0 for a bump: flip it
    return -(E * N - 2.0 * F * M + G * L) / (2.0 * (E * G - F * F))


def integrability(normals, mask=None, *, implementation: str = "auto") -> np.ndarray:
    """Difference of the mixed partials of the height implied by the normals.

    ``dp/dy - dq/dx`` with ``p = -n_x / n_z`` and ``q = -n_y / n_z`` by centred
    differences: zero (up to discretisation) where the normals come from a surface, large
    across depth discontinuities and where the normals are wrong.

    Parameters
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the sensor); NaN where there is no value.
    mask : ndarray of shape (H, W), optional
        Pixels to use.
    implementation : {"auto", "numba", "numpy"}
        One compiled pass (numba; "auto") or the numpy reference.

    Returns
    -------
    curl : ndarray of shape (H, W)
        In 1/pixel; NaN where a centred difference lacks a neighbour.
    """
    if _use_numba(implementation):
        return _curvature_numba(normals, mask)[1]
    p, q = _slopes(normals, mask)
    return _d_dy(p) - _d_dx(q)
