"""The weighted Poisson system of :func:`reconstruct.integrate` and its solvers.

The least-squares surface of a gradient field on a masked 4-neighbour grid solves the
normal equations ``D.T W D z = D.T W t`` (see :func:`reconstruct.integrate`): this
module builds the edge weights ``W`` and targets ``t`` from per-pixel gradients, the
connected components and the anchors that make each component's system non-singular,
and solves the anchored system (multigrid-preconditioned conjugate gradients, or a
sparse direct solve). :mod:`reconstruct._integrate` (one solve) and
:mod:`reconstruct._edge_weights` (repeated solves with reweighted edges) share it.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg

from reconstruct._multigrid import GridLaplacian, pcg_multigrid

__all__ = [
    "anchor_masses",
    "difference_operator",
    "edge_components",
    "edge_system",
    "grid_rhs",
    "laplacian_matrix",
    "pixel_half_weights",
    "poisson_system",
    "solve_system",
]


def edge_system(gu, gv, valid, half_weights):
    """Edge weights and edge targets of the least-squares problem.

    Parameters
    ----------
    gu, gv : ndarray of shape (H, W)
        Gradients along the column and the row.
    valid : ndarray of shape (H, W), bool
        Pixels of the domain.
    half_weights : tuple of four arrays
        ``(right, left, down, up)``: the weights of each pixel's four one-sided
        equations; ``right`` and ``left`` of shape (H, W - 1) (``right[i, j]`` belongs
        to pixel (i, j), ``left[i, j]`` to pixel (i, j + 1), both on the edge between
        them), ``down`` and ``up`` of shape (H - 1, W) likewise.

    Returns
    -------
    wx, tx : ndarray of shape (H, W - 1)
        Weight and target ``z[i, j+1] - z[i, j]`` of the horizontal edges.
    wy, ty : ndarray of shape (H - 1, W)
        Weight and target ``z[i+1, j] - z[i, j]`` of the vertical edges.

    Notes
    -----
    An edge (p, q) carries two one-sided equations, ``z_q - z_p = g_p`` with weight
    ``a`` and ``z_q - z_p = g_q`` with weight ``c``; their sum of squares equals
    ``(a + c) / 2 * (z_q - z_p - t)^2 * 2`` up to a constant, with the target
    ``t = (a g_p + c g_q) / (a + c)``. The edge weight is ``(a + c) / 2`` (1 for unit
    half-weights). Edges with a pixel outside ``valid`` have weight 0.
    """
    right, left, down, up = half_weights
    hx = valid[:, :-1] & valid[:, 1:]
    hy = valid[:-1, :] & valid[1:, :]
    a, c = np.where(hx, right, 0.0), np.where(hx, left, 0.0)
    s = a + c
    with np.errstate(invalid="ignore", divide="ignore"):
        tx = np.where(s > 0, (a * gu[:, :-1] + c * gu[:, 1:]) / np.where(s > 0, s, 1.0), 0.0)
    wx = 0.5 * s
    a, c = np.where(hy, down, 0.0), np.where(hy, up, 0.0)
    s = a + c
    with np.errstate(invalid="ignore", divide="ignore"):
        ty = np.where(s > 0, (a * gv[:-1, :] + c * gv[1:, :]) / np.where(s > 0, s, 1.0), 0.0)
    wy = 0.5 * s
    return wx, tx, wy, ty


def pixel_half_weights(weight, valid):
    """One-sided equation weights from a per-pixel weight map: each pixel's own weight."""
    w = np.where(valid, weight, 0.0)
    right, left = w[:, :-1], w[:, 1:]
    down, up = w[:-1, :], w[1:, :]
    return right, left, down, up


def difference_operator(mask):
    """Sparse forward-difference operator ``D`` of a mask and the pixel numbering.

    Parameters
    ----------
    mask : ndarray of shape (H, W), bool

    Returns
    -------
    D : scipy.sparse.csr_matrix of shape (n_edges, n_pixels)
        One row per pair of 4-neighbours inside the mask: the horizontal edges first
        (row-major over their left pixel), then the vertical ones (row-major over
        their upper pixel); each row is ``z_q - z_p`` (+1 at the right or lower pixel
        q, -1 at p). Pixels are numbered row-major over the mask.
    index : ndarray of shape (H, W), int
        The number of each pixel, -1 outside the mask.
    """
    mask = np.asarray(mask, dtype=bool)
    index = np.full(mask.shape, -1, dtype=np.int64)
    index[mask] = np.arange(int(mask.sum()))
    hx = mask[:, :-1] & mask[:, 1:]
    hy = mask[:-1, :] & mask[1:, :]
    p = np.concatenate([index[:, :-1][hx], index[:-1, :][hy]])
    q = np.concatenate([index[:, 1:][hx], index[1:, :][hy]])
    m = p.size
    rows = np.repeat(np.arange(m), 2)
    cols = np.stack([p, q], axis=1).ravel()
    vals = np.tile([-1.0, 1.0], m)
    d = scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(m, int(mask.sum())))
    return d, index


def grid_rhs(wx, tx, wy, ty):
    """Right-hand side ``D.T W t`` of the normal equations, on the grid (H, W)."""
    h, w = wx.shape[0], wy.shape[1]
    f = np.zeros((h, w))
    fx = wx * tx
    fy = wy * ty
    f[:, :-1] -= fx
    f[:, 1:] += fx
    f[:-1, :] -= fy
    f[1:, :] += fy
    return f


def edge_components(wx, wy, valid):
    """Connected components of the positive-weight edges; -1 for isolated pixels."""
    hx = valid[:, :-1] & valid[:, 1:]
    hy = valid[:-1, :] & valid[1:, :]
    if np.array_equal(wx > 0, hx) and np.array_equal(wy > 0, hy):
        labels, n = scipy.ndimage.label(valid)
        labels = labels - 1
    else:
        index = np.full(valid.shape, -1, dtype=np.int64)
        index[valid] = np.arange(int(valid.sum()))
        ex, ey = wx > 0, wy > 0
        p = np.concatenate([index[:, :-1][ex], index[:-1, :][ey]])
        q = np.concatenate([index[:, 1:][ex], index[1:, :][ey]])
        m = int(valid.sum())
        graph = scipy.sparse.coo_matrix((np.ones(p.size), (p, q)), shape=(m, m))
        n, lab = scipy.sparse.csgraph.connected_components(graph, directed=False)
        labels = np.full(valid.shape, -1, dtype=np.int64)
        labels[valid] = lab
    # isolated pixels (no positive edge) have no relative height
    degree = np.zeros(valid.shape)
    degree[:, :-1] += wx
    degree[:, 1:] += wx
    degree[:-1, :] += wy
    degree[1:, :] += wy
    labels = np.where(valid & (degree > 0), labels, -1)
    return labels, n


def anchor_masses(labels, n, wx, wy):
    """A diagonal term at one pixel of each component: exact, makes the system SPD."""
    h, w = labels.shape
    mass = np.zeros((h, w))
    flat = labels.ravel()
    inside = np.flatnonzero(flat >= 0)
    if inside.size == 0:
        return mass
    _, first = np.unique(flat[inside], return_index=True)
    scale = float(np.mean(wx[wx > 0])) if np.any(wx > 0) else 1.0
    if np.any(wy > 0):
        scale = 0.5 * (scale + float(np.mean(wy[wy > 0])))
    mass.ravel()[inside[first]] = scale
    return mass


def laplacian_matrix(wx, wy, mass, index):
    """Sparse ``D.T W D + diag(mass)`` over the pixels numbered by ``index`` (-1: none)."""
    n = int(index.max()) + 1 if index.size else 0
    ex = (index[:, :-1] >= 0) & (index[:, 1:] >= 0) & (wx > 0)
    ey = (index[:-1, :] >= 0) & (index[1:, :] >= 0) & (wy > 0)
    p = np.concatenate([index[:, :-1][ex], index[:-1, :][ey]])
    q = np.concatenate([index[:, 1:][ex], index[1:, :][ey]])
    w = np.concatenate([wx[ex], wy[ey]])
    diag = np.zeros(n)  # float even without edges (bincount of nothing is int)
    diag += np.bincount(p, w, minlength=n) + np.bincount(q, w, minlength=n)
    diag += mass[index >= 0] if n else 0.0
    rows = np.concatenate([p, q, np.arange(n)])
    cols = np.concatenate([q, p, np.arange(n)])
    vals = np.concatenate([-w, -w, diag])
    return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(n, n))


def solve_system(wx, wy, mass, f, labels, *, solver, implementation, tol, maxiter, x0=None):
    """Solve the anchored normal equations on the grid; returns (x, info)."""
    active = labels >= 0
    if solver == "direct":
        index = np.full(labels.shape, -1, dtype=np.int64)
        index[active] = np.arange(int(active.sum()))
        a = laplacian_matrix(
            wx * (active[:, :-1] & active[:, 1:]),
            wy * (active[:-1, :] & active[1:, :]),
            mass,
            index,
        )
        x = np.zeros(labels.shape)
        if a.shape[0]:
            x[active] = scipy.sparse.linalg.spsolve(a.tocsc(), f[active])
        return x, {"solver": "direct", "implementation": "scipy-superlu", "iterations": 1}
    impl = "numba" if implementation == "auto" else implementation
    op = GridLaplacian(wx, wy, mass, implementation=impl)
    x, info = pcg_multigrid(op, f, x0, tol=tol, maxiter=maxiter)
    if not info["converged"]:
        raise RuntimeError(
            f"multigrid CG did not reach tol={tol} in maxiter={maxiter} iterations "
            f"(relative residual {info['relative_residual']:.2e})"
        )
    info["solver"] = "multigrid-cg"
    return x, info


def poisson_system(gu, gv, valid, weight):
    """The anchored system of a gradient field with per-pixel weights.

    ``gu``, ``gv`` and ``valid`` are those of :func:`edge_system`; ``weight`` (H, W) is
    the confidence of each pixel (see :func:`reconstruct.integrate`), which weights its
    one-sided equations.

    Returns
    -------
    wx, tx, wy, ty : ndarray
        Edge weights and targets (see :func:`edge_system`).
    labels : ndarray of shape (H, W), int
        Component of each pixel, -1 for none (see :func:`edge_components`).
    n : int
        Number of components.
    mass : ndarray of shape (H, W)
        The anchors (see :func:`anchor_masses`).
    """
    wx, tx, wy, ty = edge_system(gu, gv, valid, pixel_half_weights(weight, valid))
    labels, n = edge_components(wx, wy, valid)
    mass = anchor_masses(labels, n, wx, wy)
    return wx, tx, wy, ty, labels, n, mass
