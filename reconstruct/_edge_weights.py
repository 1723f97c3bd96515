"""Data-driven edge weights: let edges across depth discontinuities lose their weight.

Across a depth discontinuity (a cat's leg in front of its body, a pot's handle) no
gradient of either pixel describes the jump, so the least-squares surface smears the
jump over a wide neighbourhood and bends the whole object. The edges that cross it
are those whose equation the integrated surface fits worst: after a first solve, each
edge's residual ``r = (z_q - z_p) - t`` is measured and its weight multiplied by the
Cauchy factor

    phi(r) = 1 / (1 + (r / sigma)^2),    sigma = c * median(|r|),

floored at ``floor`` (so that no component falls apart numerically), then the system
is solved again from the previous surface (warm start). This is iteratively
reweighted least squares for the Cauchy loss ``log(1 + (r / sigma)^2)``, which grows
only logarithmically for the few large residuals of the discontinuities while staying
quadratic for the many small ones of the smooth surface. ``sigma`` adapts to the
noise of the normals through the median of the residuals.
"""

from __future__ import annotations

import numpy as np

from reconstruct._poisson import grid_rhs, poisson_system, solve_system

__all__ = ["adaptive_integration", "cauchy_edge_factors", "edge_residuals"]


def edge_residuals(z, tx, ty, wx, wy):
    """Residuals of the edge equations on the surface ``z``.

    Parameters
    ----------
    z : ndarray of shape (H, W)
    tx : ndarray of shape (H, W - 1)
        Targets of the horizontal edges.
    ty : ndarray of shape (H - 1, W)
        Targets of the vertical edges.
    wx, wy : ndarray
        Edge weights of the same shapes; edges of weight 0 get residual 0.

    Returns
    -------
    rx : ndarray of shape (H, W - 1)
    ry : ndarray of shape (H - 1, W)
    """
    rx = np.where(wx > 0, z[:, 1:] - z[:, :-1] - tx, 0.0)
    ry = np.where(wy > 0, z[1:, :] - z[:-1, :] - ty, 0.0)
    return rx, ry


def cauchy_edge_factors(rx, ry, wx, wy, *, c=8.0, floor=1e-4):
    """Cauchy weight factors of the edge residuals; ``sigma = c * median(|r|)``.

    Returns
    -------
    fx : ndarray of shape (H, W - 1)
    fy : ndarray of shape (H - 1, W)
        Factors in [floor, 1] (1 where an edge does not exist).
    sigma : float
    """
    r = np.abs(np.concatenate([rx[wx > 0], ry[wy > 0]]))
    med = float(np.median(r)) if r.size else 0.0
    sigma = c * med
    if sigma <= 0.0:  # the surface fits every edge exactly: nothing to down-weight
        return np.ones_like(rx), np.ones_like(ry), 0.0
    fx = np.maximum(1.0 / (1.0 + (rx / sigma) ** 2), floor)
    fy = np.maximum(1.0 / (1.0 + (ry / sigma) ** 2), floor)
    return fx, fy, sigma


def adaptive_integration(
    gu,
    gv,
    valid,
    weight,
    *,
    solver,
    implementation,
    tol,
    maxiter,
    rounds=1,
    c=8.0,
    floor=1e-4,
):
    """Least-squares integration, then ``rounds`` Cauchy reweightings of the edges.

    Parameters
    ----------
    gu, gv : ndarray of shape (H, W)
        Gradients along the column and the row.
    valid : ndarray of shape (H, W), bool
    weight : ndarray of shape (H, W)
        Per-pixel confidence (see :func:`reconstruct.integrate`).
    solver, implementation, tol, maxiter
        As for :func:`reconstruct.integrate`.
    rounds : int
        Reweighting rounds after the first solve. One brings every DiLiGenT object
        within 1.35x of BiNI's error; a second lowers bear's and pot1's further but
        raises cow's a little and costs about as much again.
    c : float
        ``sigma`` of the Cauchy factor in units of the median absolute residual
        (8: chosen on DiLiGenT among 1.5-20; 5-12 are within 5 % of each other).
    floor : float
        Smallest weight factor.

    Returns
    -------
    z : ndarray of shape (H, W)
    labels : ndarray of shape (H, W), int
        Component of each pixel, -1 for none.
    n : int
        Number of components.
    info : dict
        Solver figures plus ``rounds``, ``total_iterations``, ``sigma`` and
        ``edge_factors`` ``(fx, fy)`` (the factors of the last round).
    """
    wx0, tx, wy0, ty, labels, n, mass = poisson_system(gu, gv, valid, weight)
    f = grid_rhs(wx0, tx, wy0, ty)
    opts = dict(solver=solver, implementation=implementation, tol=tol, maxiter=maxiter)
    z, info = solve_system(wx0, wy0, mass, f, labels, **opts)
    total = info.get("iterations", 0)
    fx, fy, sigma = np.ones_like(wx0), np.ones_like(wy0), 0.0
    for _ in range(rounds):
        rx, ry = edge_residuals(z, tx, ty, wx0, wy0)
        fx, fy, sigma = cauchy_edge_factors(rx, ry, wx0, wy0, c=c, floor=floor)
        wx, wy = wx0 * fx, wy0 * fy
        z, info = solve_system(wx, wy, mass, grid_rhs(wx, tx, wy, ty), labels, x0=z, **opts)
        total += info.get("iterations", 0)
    info.update(rounds=rounds, total_iterations=total, sigma=sigma, edge_factors=(fx, fy))
    return z, labels, n, info
