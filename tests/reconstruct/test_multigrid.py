"""The multigrid preconditioner: Galerkin coarse operators, symmetry, both kernels agree."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.ndimage
import scipy.sparse

from reconstruct._multigrid import GridLaplacian, _coarsen, pcg_multigrid
from reconstruct._poisson import laplacian_matrix

IMPLEMENTATIONS = ["numpy", "numba"]


def random_problem(h=9, w=11, seed=0):
    rng = np.random.default_rng(seed)
    mask = rng.random((h, w)) > 0.2
    wx = rng.uniform(0.1, 2.0, (h, w - 1)) * (mask[:, :-1] & mask[:, 1:])
    wy = rng.uniform(0.1, 2.0, (h - 1, w)) * (mask[:-1, :] & mask[1:, :])
    # one anchor per connected component, as integrate() places them
    labels, n = scipy.ndimage.label(mask)
    mass = np.zeros((h, w))
    for k in range(1, n + 1):
        mass[np.unravel_index(np.argmax(labels == k), mask.shape)] = rng.uniform(0.5, 2.0)
    return wx, wy, mass


def dense(wx, wy, mass):
    h, w = mass.shape
    index = np.arange(h * w).reshape(h, w)
    return laplacian_matrix(wx, wy, mass, index).toarray()


def aggregation(h, w):
    hc, wc = (h + 1) // 2, (w + 1) // 2
    rows = np.arange(h * w)
    r, c = np.divmod(rows, w)
    cols = (r // 2) * wc + c // 2
    return scipy.sparse.csr_matrix((np.ones(h * w), (rows, cols)), shape=(h * w, hc * wc))


@pytest.mark.parametrize("shape", [(9, 11), (8, 8), (1, 7), (5, 1)])
def test_coarse_operator_is_the_galerkin_product(shape):
    wx, wy, mass = random_problem(*shape)
    p = aggregation(*shape).toarray()
    expected = p.T @ dense(wx, wy, mass) @ p
    np.testing.assert_allclose(dense(*_coarsen(wx, wy, mass)), expected, atol=1e-12)


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_vcycle_is_symmetric_positive_definite(implementation):
    wx, wy, mass = random_problem(11, 13, seed=1)
    op = GridLaplacian(wx, wy, mass, implementation=implementation)
    active = op.levels[0]["active"].astype(bool)
    n = int(active.sum())
    m = np.zeros((n, n))
    for k in range(n):
        e = np.zeros(active.shape)
        e[np.nonzero(active)[0][k], np.nonzero(active)[1][k]] = 1.0
        m[:, k] = op.vcycle(e)[active]
    np.testing.assert_allclose(m, m.T, atol=1e-10)
    assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0


def test_numba_and_numpy_kernels_agree():
    wx, wy, mass = random_problem(40, 33, seed=2)
    f = np.random.default_rng(3).standard_normal(mass.shape)
    a = GridLaplacian(wx, wy, mass, implementation="numpy")
    b = GridLaplacian(wx, wy, mass, implementation="numba")
    np.testing.assert_allclose(a.vcycle(f), b.vcycle(f), atol=1e-12)
    np.testing.assert_allclose(a.matvec(f), b.matvec(f), atol=1e-12)


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_pcg_solves_and_reports(implementation):
    wx, wy, mass = random_problem(30, 40, seed=4)
    op = GridLaplacian(wx, wy, mass, implementation=implementation)
    active = op.levels[0]["active"].astype(bool)
    f = np.random.default_rng(5).standard_normal(mass.shape) * active
    x, info = pcg_multigrid(op, f, tol=1e-10)
    assert info["converged"] and info["implementation"] == implementation
    np.testing.assert_allclose(op.matvec(x)[active], f[active], atol=1e-8)
    _, short = pcg_multigrid(op, f, tol=1e-14, maxiter=2)
    assert not short["converged"] and short["iterations"] == 2
