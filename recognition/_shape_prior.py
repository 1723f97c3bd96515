"""A PCA face shape model as a height prior on an image grid.

Photometric stereo under lights near the camera axis fixes a face's fine relief but hardly
its large-scale shape. A statistical shape model (mean face plus PCA components, e.g. the
Surrey Face Model) restricts that shape to plausible faces: rendered once onto the image
grid as a height map that is linear in the model's coefficients
(:func:`model_height_basis`), it is fitted to a subject's integrated height by ridge
regression with the height's plane (offset and tilt, which say more about the pose and
the lights than about the face) left out (:func:`fit_model_height`). The slopes of a
height's plane can be scaled or removed on their own (:func:`scale_tilt`).

Axes: x to the image's right, y up, z toward the camera; row index grows downward
(y = -row). Model coordinates use the same axes (in millimetres); heights on the grid are
in pixel units.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from _checks import check_array, check_mask


def _rasterise(points, z, triangles, shape):
    """Front-most triangle and barycentric weights at every pixel centre (a z-buffer).

    ``points`` (N, 2) are (column, row) positions, ``z`` (N,) the heights toward the
    camera. Returns the vertex indices (H, W, 3) and weights (H, W, 3) of the triangle
    seen at each pixel and the covered pixels (H, W).
    """
    H, W = shape
    zbuf = np.full(shape, -np.inf)
    tri_of = np.full(shape, -1, dtype=np.intp)
    weights = np.zeros(shape + (3,))
    for t, (i, j, k) in enumerate(triangles):
        (ca, ra), (cb, rb), (cc, rc) = points[i], points[j], points[k]
        den = (rb - rc) * (ca - cc) + (cc - cb) * (ra - rc)
        if abs(den) < 1e-12:  # degenerate in the image plane: seen edge-on
            continue
        c0 = max(int(np.ceil(min(ca, cb, cc))), 0)
        c1 = min(int(np.floor(max(ca, cb, cc))), W - 1)
        r0 = max(int(np.ceil(min(ra, rb, rc))), 0)
        r1 = min(int(np.floor(max(ra, rb, rc))), H - 1)
        if c0 > c1 or r0 > r1:
            continue
        rr, col = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
        l1 = ((rb - rc) * (col - cc) + (cc - cb) * (rr - rc)) / den
        l2 = ((rc - ra) * (col - cc) + (ca - cc) * (rr - rc)) / den
        l3 = 1.0 - l1 - l2
        zz = l1 * z[i] + l2 * z[j] + l3 * z[k]
        inside = (l1 >= -1e-9) & (l2 >= -1e-9) & (l3 >= -1e-9)
        front = inside & (zz > zbuf[rr, col])
        if not front.any():
            continue
        rr, col = rr[front], col[front]
        zbuf[rr, col] = zz[front]
        tri_of[rr, col] = t
        weights[rr, col] = np.stack([l1[front], l2[front], l3[front]], axis=-1)
    covered = tri_of >= 0
    vertices = np.asarray(triangles)[np.maximum(tri_of, 0)]
    return vertices, weights, covered


def model_height_basis(mean, basis, variances, triangles, shape, *, scale, center):
    """A PCA shape model rendered onto an image grid as a linear height model.

    The mean mesh is projected orthographically (``column = center[0] + scale * x``,
    ``row = center[1] - scale * y``) and z-buffered: each pixel centre takes the front-most
    triangle of the mean face and its barycentric weights. With those weights fixed, the
    height at a pixel is linear in the coefficients: ``mean_height + basis_height @ c``,
    where ``c`` is in units of the components' standard deviations (``c ~ N(0, 1)`` for a
    face of the model's population). The components' in-plane displacements are ignored
    (the grid is aligned on the subject's eyes and mouth, which they would move).

    Parameters
    ----------
    mean : ndarray of shape (N, 3)
        Mean vertex positions (x right, y up, z toward the camera), e.g. millimetres.
    basis : ndarray of shape (N, 3, K)
        PCA components (orthonormal or not) in the units of ``mean``.
    variances : ndarray of shape (K,)
        Variance of each component's coefficient (the PCA eigenvalues).
    triangles : ndarray of shape (T, 3), int
        Vertex indices of the mesh triangles.
    shape : (H, W)
        The image grid.
    scale : float
        Pixels per model unit, in the image plane and in height (orthographic).
    center : (float, float)
        (column, row) of the model's origin on the grid.

    Returns
    -------
    mean_height : ndarray of shape (H, W)
        Height of the mean face in pixel units; NaN where the mesh does not cover the grid.
    basis_height : ndarray of shape (H, W, K)
        Height change per unit coefficient; NaN where the mesh does not cover the grid.
    """
    mean = check_array("mean", mean, ndim=2, finite=True, dtype=float)
    n = mean.shape[0]
    if mean.shape[1] != 3:
        raise ValueError(f"mean must have shape (N, 3); got {mean.shape}")
    basis = check_array("basis", basis, ndim=3, finite=True, dtype=float)
    if basis.shape[:2] != (n, 3):
        raise ValueError(f"basis must have shape ({n}, 3, K); got {basis.shape}")
    k = basis.shape[2]
    variances = check_array("variances", variances, shape=(k,), finite=True, dtype=float)
    if np.any(variances < 0):
        raise ValueError("variances must be non-negative")
    triangles = np.asarray(triangles)
    if triangles.ndim != 2 or triangles.shape[1] != 3 or triangles.dtype.kind not in "iu":
        raise ValueError(f"triangles must be integers of shape (T, 3); got {triangles.shape}")
    if triangles.size and (triangles.min() < 0 or triangles.max() >= n):
        raise ValueError(f"triangles must index the {n} vertices")
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise ValueError(f"shape must be (H, W) with positive entries; got {shape}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number; got {scale!r}")
    cx, cy = (float(v) for v in center)
    points = np.column_stack([cx + scale * mean[:, 0], cy - scale * mean[:, 1]])
    vertices, weights, covered = _rasterise(points, mean[:, 2], triangles, shape)
    dz = basis[:, 2, :] * np.sqrt(variances)
    mean_height = scale * np.einsum("hwj,hwj->hw", weights, mean[vertices, 2])
    basis_height = scale * np.einsum("hwj,hwjk->hwk", weights, dz[vertices])
    mean_height[~covered] = np.nan
    basis_height[~covered] = np.nan
    return mean_height, basis_height


def _plane_design(shape, mask):
    rows, cols = np.nonzero(mask)
    return np.column_stack([np.ones(rows.size), rows, cols]).astype(float)


def fit_model_height(height, mean_height, basis_height, *, reg=30.0, mask=None):
    """Ridge fit of a linear height model to a height map, its plane left out.

    Minimises ``||P (mean_height + basis_height @ c - height)||^2 + reg ||c||^2`` over the
    pixels where all three are finite, with ``P`` the projection that removes a plane
    ``a + b row + d column`` (so the height's offset and tilt do not drive the shape).

    Parameters
    ----------
    height : ndarray of shape (H, W)
        The measured height (e.g. integrated photometric stereo), pixel units.
    mean_height : ndarray of shape (H, W)
    basis_height : ndarray of shape (H, W, K)
        The linear model, as :func:`model_height_basis` gives it (coefficients in standard
        deviations, so ``reg`` is the noise variance of the height in squared pixels).
    reg : float
        Ridge weight (non-negative).
    mask : ndarray of shape (H, W), bool, optional
        Pixels to fit (default: all finite ones).

    Returns
    -------
    fitted : ndarray of shape (H, W)
        ``mean_height + basis_height @ c``, with the model's own plane (NaN where the model
        does not cover the grid).
    coefficients : ndarray of shape (K,)
    """
    h = check_array("height", height, ndim=2, dtype=float)
    mh = check_array("mean_height", mean_height, shape=h.shape, dtype=float)
    bh = check_array("basis_height", basis_height, ndim=3, dtype=float)
    if bh.shape[:2] != h.shape:
        raise ValueError(f"basis_height must have shape {h.shape + (bh.shape[2],)}; got {bh.shape}")
    if not (np.isfinite(reg) and reg >= 0):
        raise ValueError(f"reg must be a non-negative number; got {reg!r}")
    m = check_mask("mask", mask, h.shape)
    m = m & np.isfinite(h) & np.isfinite(mh) & np.all(np.isfinite(bh), axis=-1)
    k = bh.shape[2]
    if m.sum() < k + 3 and reg == 0:
        raise ValueError(f"{m.sum()} pixels cannot fix {k} coefficients and a plane without reg")
    q, _ = np.linalg.qr(_plane_design(h.shape, m))
    a = bh[m]
    a = a - q @ (q.T @ a)
    y = h[m] - mh[m]
    y = y - q @ (q.T @ y)
    coefficients = np.linalg.solve(a.T @ a + reg * np.eye(k), a.T @ y)
    return mh + bh @ coefficients, coefficients


def scale_tilt(height, *, column=1.0, row=1.0, mask=None):
    """Scale the slopes of a height map's least-squares plane.

    Fits ``a + b_row (row - row_0) + b_col (col - col_0)`` over the pixels of ``mask``
    (centred on their mean position) and returns ``height + (row - 1) b_row (row - row_0)
    + (column - 1) b_col (col - col_0)``: the plane's slopes times ``row`` and ``column``,
    the rest of the relief and the height at the centre kept. ``column=0`` levels the
    height from left to right, the left-right symmetry of a face seen from the front; a
    column slope of photometric stereo under near-frontal lights is mostly the error of the
    light calibration (a generalised bas-relief tilt), which the images cannot fix.

    Parameters
    ----------
    height : ndarray of shape (H, W)
        Height toward the camera in pixel units; NaN where there is no surface.
    column, row : float
        Factors on the column (x) and row slopes (1 keeps a slope, 0 removes it).
    mask : ndarray of shape (H, W), bool, optional
        Pixels to fit the plane to (default: all finite heights).

    Returns
    -------
    ndarray of shape (H, W)
        NaN where ``height`` is NaN.
    """
    h = check_array("height", height, ndim=2, dtype=float)
    for name, v in (("column", column), ("row", row)):
        if not np.isfinite(v):
            raise ValueError(f"{name} must be a finite number; got {v!r}")
    m = check_mask("mask", mask, h.shape) & np.isfinite(h)
    if m.sum() < 3:
        raise ValueError(f"a plane needs at least 3 finite pixels in mask; got {m.sum()}")
    design = _plane_design(h.shape, m)
    centre = design[:, 1:].mean(axis=0)
    design[:, 1:] -= centre
    (_, b_row, b_col), *_ = np.linalg.lstsq(design, h[m], rcond=None)
    rows, cols = np.mgrid[: h.shape[0], : h.shape[1]]
    return (
        h
        + (float(row) - 1.0) * b_row * (rows - centre[0])
        + (float(column) - 1.0) * b_col * (cols - centre[1])
    )


def fill_harmonic(height):
    """Fill the NaNs of a height map by the harmonic (Laplace) interpolation of the rest.

    Parameters
    ----------
    height : ndarray of shape (H, W)
        At least one finite value.

    Returns
    -------
    ndarray of shape (H, W)
        ``height`` where finite; elsewhere the solution of Laplace's equation (mean of the
        four neighbours, reflecting borders) with the finite values as boundary condition.
    """
    h = check_array("height", height, ndim=2, dtype=float)
    known = np.isfinite(h)
    if not known.any():
        raise ValueError("height has no finite value to interpolate from")
    if known.all():
        return h.copy()
    H, W = h.shape
    idx = np.arange(H * W).reshape(H, W)
    rows, cols, vals = [], [], []
    rhs = np.where(known, h, 0.0).ravel()
    diag = np.zeros(H * W)
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        r0, r1 = max(0, -dr), H - max(0, dr)
        c0, c1 = max(0, -dc), W - max(0, dc)
        here = idx[r0:r1, c0:c1].ravel()
        there = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc].ravel()
        diag[here] += 1.0
        rows.append(here)
        cols.append(there)
        vals.append(-np.ones(here.size))
    unknown = ~known.ravel()
    lap = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(H * W,) * 2
    ) + sp.diags(diag)
    sub = lap[unknown][:, unknown]
    b = -(lap[unknown][:, ~unknown] @ rhs[~unknown])
    out = h.copy().ravel()
    out[unknown] = spsolve(sub.tocsc(), b)
    return out.reshape(H, W)
