"""Surfaces from normal maps: weighted Poisson integration and Frankot-Chellappa.

Conventions: x is the image's right (the column index), y is up (y = -row) and z points
toward the camera. An orthographic height z(x, y) has normals proportional to
(-dz/dx, -dz/dy, 1), so on the pixel grid ``dz/dcol = -nx / nz`` and
``dz/drow = +ny / nz``.
"""

from __future__ import annotations

import numpy as np
import scipy.fft
import scipy.ndimage

from _checks import (
    check_array,
    check_mask,
    check_normals,
    check_option,
    float_dtype,
)
from reconstruct._edge_weights import adaptive_integration
from reconstruct._poisson import grid_rhs, poisson_system, solve_system

__all__ = ["frankot_chellappa", "integrate"]

_METHODS = ("poisson", "frankot_chellappa")
_SOLVERS = ("auto", "multigrid", "direct")
_IMPLEMENTATIONS = ("auto", "numba", "numpy")
_DISCONTINUITIES = ("smooth", "adaptive")


# --------------------------------------------------------------------------- gradients


def _check_intrinsics(intrinsics) -> np.ndarray:
    k = check_array("intrinsics", intrinsics, shape=(3, 3), finite=True, dtype=np.float64)
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0.0:
        raise ValueError(
            "intrinsics must be an upper-triangular camera matrix with last row (0, 0, 1); "
            f"got {k.tolist()}"
        )
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError(f"intrinsics must have positive focal lengths; got {k[0, 0]}, {k[1, 1]}")
    return k


def pixel_gradients(normals, valid, intrinsics=None):
    """Gradients on the pixel grid of the quantity that is integrated.

    Parameters
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals in camera axes (x right, y up, z toward the camera).
    valid : ndarray of shape (H, W), bool
        Pixels to use; pixels whose normal has no finite gradient are removed.
    intrinsics : ndarray of shape (3, 3), optional
        Camera matrix ``K`` (OpenCV image axes: column u right, row v down). Without
        it the projection is orthographic.

    Returns
    -------
    gu, gv : ndarray of shape (H, W)
        Derivatives along the column and the row: of the height ``z`` (orthographic,
        pixel units) or of the log-depth ``log d`` (perspective). Zero where not valid.
    valid : ndarray of shape (H, W), bool
        The pixels that have a gradient.

    Notes
    -----
    Perspective: the point seen at pixel (u, v) is ``P = d r(u, v)`` with the ray
    ``r = (X, -Y, -1)`` for ``(X, Y, 1) = K^-1 (u, v, 1)`` (our axes; the camera looks
    along -z) and depth ``d > 0`` along the optical axis. The normal is orthogonal to
    ``dP/du = d_u r + d r_u``, hence ``d(log d)/du = -(n . r_u) / (n . r)`` and likewise
    for v. Pixels with ``n . r >= 0`` (surface seen edge-on or from behind) are not
    valid.
    """
    n = normals.astype(np.float64, copy=False)
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    h, w = valid.shape
    with np.errstate(invalid="ignore", divide="ignore"):
        if intrinsics is None:
            denom = nz
            ok = valid & (nz > 0)
            gu = -nx / np.where(ok, denom, 1.0)
            gv = ny / np.where(ok, denom, 1.0)
        else:
            kinv = np.linalg.inv(intrinsics)
            u = np.arange(w, dtype=np.float64)[None, :]
            v = np.arange(h, dtype=np.float64)[:, None]
            # ray in OpenCV axes (x right, y down, z forward) for each pixel
            rx = kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2]
            ry = kinv[1, 1] * v + kinv[1, 2]
            # our axes: (rx, -ry, -1); derivatives along u and v
            n_dot_r = nx * rx - ny * ry - nz
            n_dot_ru = nx * kinv[0, 0]
            n_dot_rv = nx * kinv[0, 1] - ny * kinv[1, 1]
            ok = valid & (n_dot_r < 0)
            safe = np.where(ok, n_dot_r, -1.0)
            gu = -n_dot_ru / safe
            gv = -n_dot_rv / safe
    ok &= np.isfinite(gu) & np.isfinite(gv)
    gu = np.where(ok, gu, 0.0)
    gv = np.where(ok, gv, 0.0)
    return gu, gv, ok


def _component_mean_free(x, labels, n):
    out = np.full(labels.shape, np.nan)
    inside = labels >= 0
    if not inside.any():
        return out
    lab = labels[inside]
    sums = np.bincount(lab, x[inside], minlength=n)
    counts = np.bincount(lab, minlength=n)
    means = sums / np.maximum(counts, 1)
    out[inside] = x[inside] - means[lab]
    return out


# --------------------------------------------------------------------------- public


def _prepare(normals, mask, weight, intrinsics):
    normals = check_normals("normals", normals)
    shape = normals.shape[:2]
    mask = check_mask("mask", mask, shape)
    valid = mask & np.all(np.isfinite(normals), axis=2)
    if weight is not None:
        weight = check_array("weight", weight, ndim=2).astype(np.float64)
        if weight.shape != shape:
            raise ValueError(f"weight must have shape {shape}; got {weight.shape}")
        bad = valid & ~(np.isfinite(weight) & (weight >= 0))
        if bad.any():
            raise ValueError(
                f"weight must be finite and non-negative inside the mask; {int(bad.sum())} "
                "pixels are not"
            )
    k = None if intrinsics is None else _check_intrinsics(intrinsics)
    return normals, valid, weight, k


def _bounding_box(valid):
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    if rows.size == 0:
        return None
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


def _integrate_box(normals, valid, weight, k, box, discontinuities, solve):
    """Poisson integration of the pixels inside ``box`` (the mask's bounding box).

    Returns the height of the box (component means removed; the depth under
    perspective), the component labels, their number and the solver's info.
    """
    # crop to the box (the intrinsics' principal point moves with it)
    if k is not None:
        k = k.copy()
        k[0, 2] -= box[1].start
        k[1, 2] -= box[0].start
    gu, gv, ok = pixel_gradients(normals[box], valid[box], k)
    w = np.ones(ok.shape) if weight is None else weight[box]
    if discontinuities == "adaptive":
        z, labels, n, info = adaptive_integration(gu, gv, ok, w, **solve)
    else:
        wx, tx, wy, ty, labels, n, mass = poisson_system(gu, gv, ok, w)
        f = grid_rhs(wx, tx, wy, ty)
        z, info = solve_system(wx, wy, mass, f, labels, **solve)
    z = _component_mean_free(z, labels, n)
    if k is not None:
        z = np.exp(z)
    return z, labels, n, info


def integrate(
    normals,
    mask=None,
    *,
    weight=None,
    method="poisson",
    intrinsics=None,
    discontinuities="smooth",
    solver="auto",
    implementation="auto",
    tol=1e-6,
    maxiter=500,
    return_info=False,
):
    r"""Integrate a normal map into a height (orthographic) or depth (perspective) map.

    Parameters
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals in camera axes: x to the image's right, y up, z toward the camera
        (the row index grows downward, so y = -row). NaN where undefined; such pixels
        leave the mask, as do pixels whose normal does not face the camera.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to integrate (default: all pixels with a normal). Every 4-connected
        component is integrated independently; holes are simply absent pixels.
    weight : ndarray of shape (H, W), optional
        Non-negative confidence of each pixel's normal (for example the photometric
        weight mask). It weights the pixel's one-sided equations (see Notes).
        Default: 1 everywhere.
    method : {"poisson", "frankot_chellappa"}
        Weighted least squares on the masked grid, or the FFT baseline (which ignores
        ``weight`` and the mask's shape, see :func:`frankot_chellappa`).
    intrinsics : ndarray of shape (3, 3), optional
        Camera matrix ``K`` of the image (column u right, row v down). With it the
        normals are perspective: the log-depth is integrated.
    discontinuities : {"smooth", "adaptive"}
        "smooth" assumes the surface continuous over the mask. "adaptive" lets edges
        across depth discontinuities lose their weight, by iterative reweighting from
        the residuals of the integrated surface (:mod:`reconstruct._edge_weights`).
    solver : {"auto", "multigrid", "direct"}
        Multigrid-preconditioned conjugate gradients (linear time and memory; "auto")
        or a sparse direct solve (SuperLU; the reference, not linear).
    implementation : {"auto", "numba", "numpy"}
        Kernels of the multigrid solver ("auto": numba).
    tol : float
        Relative residual at which the multigrid solver stops.
    maxiter : int
        Maximum conjugate-gradient iterations.
    return_info : bool
        Also return a dict describing the solve (solver, iterations, residual,
        components, and for "adaptive" the edge weight factors). Edge arrays in it
        cover the mask's bounding box, whose top-left pixel is ``info["offset"]``.

    Returns
    -------
    height : ndarray of shape (H, W)
        NaN outside the mask and at isolated pixels (which have no neighbour to be
        relative to). Orthographic: height toward the camera in pixel units (multiply
        by the pixel size to get lengths), each connected component with mean zero.
        Perspective: depth along the optical axis (positive), known up to one scale
        per component; each component is normalised to a geometric mean depth of 1
        (its log-depth has mean zero). The dtype follows ``normals`` (float32 stays
        float32, otherwise float64).
    info : dict
        Only with ``return_info``.

    Notes
    -----
    Let ``g`` be the per-pixel gradient on the grid (``gu = dz/dcol = -nx/nz``,
    ``gv = dz/drow = ny/nz`` orthographically; the log-depth derivatives
    ``-(n . r_u)/(n . r)`` and ``-(n . r_v)/(n . r)`` for the ray ``r`` of each pixel
    under perspective). Every pair of 4-neighbours p, q inside the mask (q right of
    or below p) gives two one-sided equations, ``z_q - z_p = g_p`` with weight
    ``a_pq`` and ``z_q - z_p = g_q`` with weight ``c_pq``; with a weight map these
    are the weights of p and q. Minimising ``sum a (z_q - z_p - g_p)^2 +
    c (z_q - z_p - g_q)^2`` is, up to a constant, minimising
    ``||W^{1/2} (D z - t)||^2`` with the forward-difference operator ``D``
    (n_edges x n_pixels), the edge weights ``W = diag((a + c)/2)`` and the targets
    ``t = (a g_p + c g_q)/(a + c)``; its normal equations are

    .. math:: D^T W D \, z = D^T W t ,

    a weighted graph Laplacian, singular by one constant per connected component. A
    positive diagonal entry added at one pixel of each component fixes that
    constant without changing the solution's shape (the anchored solution also
    solves the singular system); the component mean is then removed. The system is
    solved by conjugate gradients preconditioned with one symmetric V-cycle of a 2x2
    aggregation multigrid with red-black Gauss-Seidel smoothing
    (:mod:`reconstruct._multigrid`), so time and memory grow linearly with the
    pixel count.
    """
    check_option("method", method, _METHODS)
    check_option("discontinuities", discontinuities, _DISCONTINUITIES)
    check_option("solver", solver, _SOLVERS)
    check_option("implementation", implementation, _IMPLEMENTATIONS)
    out_dtype = float_dtype(normals)
    if method == "frankot_chellappa":
        height = frankot_chellappa(normals, mask, intrinsics=intrinsics)
        return (height, {"solver": "fft"}) if return_info else height
    normals, valid, weight, k = _prepare(normals, mask, weight, intrinsics)
    height = np.full(valid.shape, np.nan, dtype=out_dtype)
    box = _bounding_box(valid)
    if box is None:
        info = {"solver": None, "components": 0, "pixels": 0}
        return (height, info) if return_info else height
    solver = "multigrid" if solver == "auto" else solver
    solve = dict(solver=solver, implementation=implementation, tol=tol, maxiter=maxiter)
    z, labels, n, info = _integrate_box(normals, valid, weight, k, box, discontinuities, solve)
    height[box] = z
    info.update(
        components=int(n),
        pixels=int(np.sum(labels >= 0)),
        offset=(int(box[0].start), int(box[1].start)),
    )
    return (height, info) if return_info else height


def frankot_chellappa(normals, mask=None, *, intrinsics=None):
    """Frankot-Chellappa integration: the least-squares integrable surface by FFT.

    Parameters
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the camera; y = -row), NaN where
        undefined.
    mask : ndarray of shape (H, W), bool, optional
        Pixels whose gradients are used and whose height is returned. Outside it the
        gradient is set to zero; the whole (periodic) image is solved at once, as in
        the original method, so components are not separated.
    intrinsics : ndarray of shape (3, 3), optional
        Camera matrix; with it the log-depth gradients are integrated (as in
        :func:`integrate`).

    Returns
    -------
    height : ndarray of shape (H, W)
        Same conventions as :func:`integrate`: NaN outside the mask, mean zero over
        each connected component (orthographic, pixel units) or geometric mean depth
        1 per component (perspective).

    Notes
    -----
    With ``p = dz/dcol`` and ``q = dz/drow`` and their 2-D discrete Fourier transforms
    P and Q at angular frequencies (wu, wv), the periodic surface closest to the
    gradient field in the least-squares sense is
    ``Z = -i (wu P + wv Q) / (wu^2 + wv^2)`` with ``Z(0, 0) = 0`` (Frankot and
    Chellappa, PAMI 1988).
    """
    out_dtype = float_dtype(normals)
    normals, valid, _, k = _prepare(normals, mask, None, intrinsics)
    gu, gv, ok = pixel_gradients(normals, valid, k)
    h, w = ok.shape
    pu = scipy.fft.rfft2(gu)
    pv = scipy.fft.rfft2(gv)
    wu = 2.0 * np.pi * scipy.fft.rfftfreq(w)[None, :]
    wv = 2.0 * np.pi * scipy.fft.fftfreq(h)[:, None]
    denom = wu**2 + wv**2
    denom[0, 0] = 1.0
    zf = -1j * (wu * pu + wv * pv) / denom
    zf[0, 0] = 0.0
    z = scipy.fft.irfft2(zf, s=(h, w))
    labels, n = scipy.ndimage.label(ok)
    labels = labels - 1
    z = _component_mean_free(z, labels, n)
    if k is not None:
        z = np.exp(z)
    return z.astype(out_dtype)
