"""Weighted Poisson integration and Frankot-Chellappa against analytic surfaces."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import frankot_chellappa, integrate
from reconstruct._integrate import pixel_gradients
from reconstruct._poisson import difference_operator, edge_system, grid_rhs, laplacian_matrix

IMPLEMENTATIONS = ["numpy", "numba"]


# --------------------------------------------------------------------------- helpers


def grid(h, w):
    rows, cols = np.mgrid[0:h, 0:w].astype(float)
    x = cols - (w - 1) / 2
    y = -(rows - (h - 1) / 2)
    return x, y


def normals_of_height(zx, zy):
    """Unit normals of an orthographic height with derivatives dz/dx, dz/dy."""
    n = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def paraboloid(h=40, w=50, c=0.01):
    x, y = grid(h, w)
    z = c * (x**2 + 0.5 * y**2)
    return z, normals_of_height(2 * c * x, c * y)


def sphere_cap(h=60, w=70, r=40.0):
    x, y = grid(h, w)
    mask = x**2 + y**2 < (0.85 * r) ** 2
    zz = np.sqrt(np.clip(r**2 - x**2 - y**2, 1e-9, None))
    n = np.stack([x / r, y / r, zz / r], axis=-1)
    n[~mask] = np.nan
    return zz, n, mask


def perspective_scene(h=60, w=80, f=300.0):
    """A bumpy surface in front of a pinhole camera: depth, normals and K."""
    k = np.array([[f, 0.0, w / 2 - 0.3], [0.0, f * 1.02, h / 2 + 0.7], [0.0, 0.0, 1.0]])
    v, u = np.mgrid[0:h, 0:w].astype(float)
    du, dv = (u - w / 2) / w, (v - h / 2) / h
    depth = 10.0 + 1.5 * (du**2 + dv**2) - 0.8 * np.exp(-8 * (du**2 + dv**2))
    # analytic derivatives of the depth along u and v
    e = np.exp(-8 * (du**2 + dv**2))
    d_u = (3.0 * du + 12.8 * du * e) / w
    d_v = (3.0 * dv + 12.8 * dv * e) / h
    kinv = np.linalg.inv(k)
    ray = np.stack(
        [
            kinv[0, 0] * u + kinv[0, 1] * v + kinv[0, 2],
            -(kinv[1, 1] * v + kinv[1, 2]),
            -np.ones_like(u),
        ],
        axis=-1,
    )
    r_u = np.array([kinv[0, 0], 0.0, 0.0])
    r_v = np.array([kinv[0, 1], -kinv[1, 1], 0.0])
    p_u = d_u[..., None] * ray + depth[..., None] * r_u
    p_v = d_v[..., None] * ray + depth[..., None] * r_v
    n = np.cross(p_v, p_u)  # points toward the camera (+z) in our axes
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    assert np.all(n[..., 2] > 0)
    return depth, n, k


def remove_mean(z, mask):
    out = np.where(mask, z, np.nan)
    return out - np.nanmean(out)


# --------------------------------------------------------------------------- operators


def test_difference_operator_1x2():
    d, index = difference_operator(np.ones((1, 2), bool))
    np.testing.assert_array_equal(d.toarray(), [[-1, 1]])
    np.testing.assert_array_equal(index, [[0, 1]])


def test_difference_operator_2x2():
    d, _ = difference_operator(np.ones((2, 2), bool))
    expected = [
        [-1, 1, 0, 0],  # horizontal, row 0
        [0, 0, -1, 1],  # horizontal, row 1
        [-1, 0, 1, 0],  # vertical, column 0
        [0, -1, 0, 1],  # vertical, column 1
    ]
    np.testing.assert_array_equal(d.toarray(), expected)


def test_difference_operator_l_shape():
    mask = np.array([[1, 0], [1, 1]], bool)
    d, index = difference_operator(mask)
    np.testing.assert_array_equal(index, [[0, -1], [1, 2]])
    np.testing.assert_array_equal(d.toarray(), [[0, -1, 1], [-1, 1, 0]])


def test_laplacian_is_dt_w_d_on_l_shape():
    mask = np.array([[1, 0, 0], [1, 1, 1]], bool)
    d, index = difference_operator(mask)
    wx = np.array([[0.0, 0.0], [2.0, 3.0]])  # edges of row 1: (1,0)-(1,1), (1,1)-(1,2)
    wy = np.array([[5.0, 0.0, 0.0]])  # edge (0,0)-(1,0)
    mass = np.zeros(mask.shape)
    a = laplacian_matrix(wx, wy, mass, index).toarray()
    # hand-written: pixels 0=(0,0), 1=(1,0), 2=(1,1), 3=(1,2)
    expected = np.array(
        [
            [5.0, -5.0, 0.0, 0.0],
            [-5.0, 7.0, -2.0, 0.0],
            [0.0, -2.0, 5.0, -3.0],
            [0.0, 0.0, -3.0, 3.0],
        ]
    )
    np.testing.assert_array_equal(a, expected)
    w = np.diag([2.0, 3.0, 5.0])  # rows of D: two horizontal edges then the vertical one
    np.testing.assert_allclose(d.T @ w @ d.toarray(), expected)


def test_edge_targets_are_weighted_averages_of_the_two_pixels():
    gu = np.array([[1.0, 3.0]])
    gv = np.zeros((1, 2))
    valid = np.ones((1, 2), bool)
    right, left = np.array([[1.0]]), np.array([[3.0]])
    wx, tx, wy, ty = edge_system(gu, gv, valid, (right, left, np.zeros((0, 2)), np.zeros((0, 2))))
    np.testing.assert_allclose(wx, [[2.0]])
    np.testing.assert_allclose(tx, [[(1 * 1 + 3 * 3) / 4]])
    np.testing.assert_allclose(grid_rhs(wx, tx, wy, ty), [[-5.0, 5.0]])


def test_gradient_signs_follow_the_axis_convention():
    # a plane rising to the right (x) and upward (y = -row): z = 2 x + 3 y
    n = np.broadcast_to(normals_of_height(np.array(2.0), np.array(3.0)), (3, 3, 3))
    gu, gv, ok = pixel_gradients(n, np.ones((3, 3), bool))
    np.testing.assert_allclose(gu, 2.0)
    np.testing.assert_allclose(gv, -3.0)  # z decreases as the row grows
    assert ok.all()


# --------------------------------------------------------------------------- orthographic


@pytest.mark.parametrize("solver", ["direct", "multigrid"])
def test_paraboloid_is_exact(solver):
    z, n = paraboloid()
    mask = np.ones(z.shape, bool)
    h = integrate(n, mask, solver=solver)
    # the trapezoid edge targets are exact for quadratic heights
    np.testing.assert_allclose(h, remove_mean(z, mask), atol=1e-4)


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_sphere_cap_orthographic(implementation):
    z, n, mask = sphere_cap()
    h = integrate(n, mask, implementation=implementation)
    err = np.abs(h - remove_mean(z, mask))[mask]
    assert np.isnan(h[~mask]).all()
    assert err.max() < 0.05  # pixels, on a 40-pixel sphere
    hf = frankot_chellappa(n, mask)
    assert err.mean() < 0.2 * np.nanmean(np.abs(hf - remove_mean(z, mask)))


def test_annulus_hole_and_nan_normals():
    z, n = paraboloid(50, 50)
    x, y = grid(50, 50)
    mask = (x**2 + y**2 < 24**2) & (x**2 + y**2 > 8**2)
    n = n.copy()
    n[~mask] = np.nan
    h = integrate(n)  # mask from the finite normals
    assert np.isnan(h[~mask]).all()
    np.testing.assert_allclose(h[mask], remove_mean(z, mask)[mask], atol=1e-4)


def test_two_components_are_integrated_independently():
    z, n = paraboloid(40, 60)
    mask = np.zeros(z.shape, bool)
    mask[5:35, 3:25] = True
    mask[10:30, 35:58] = True
    h = integrate(n, mask)
    for part in (np.s_[:, :30], np.s_[:, 30:]):
        sub = np.zeros_like(mask)
        sub[part] = mask[part]
        assert abs(np.mean(h[sub])) < 1e-8
        np.testing.assert_allclose(h[sub], remove_mean(z, sub)[sub], atol=1e-4)
        alone = integrate(n, sub)
        np.testing.assert_allclose(alone[sub], h[sub], atol=1e-5)


def test_isolated_pixel_has_no_height():
    _, n = paraboloid(10, 10)
    mask = np.zeros((10, 10), bool)
    mask[2:6, 2:6] = True
    mask[8, 8] = True
    h = integrate(n, mask)
    assert np.isnan(h[8, 8])
    assert np.isfinite(h[2:6, 2:6]).all()


@pytest.mark.parametrize("solver", ["direct", "multigrid"])
def test_mask_without_neighbours_has_no_height(solver):
    _, n = paraboloid(6, 6)
    checkerboard = (np.add.outer(np.arange(6), np.arange(6)) % 2).astype(bool)
    assert np.isnan(integrate(n, checkerboard, solver=solver)).all()
    assert np.isnan(integrate(n, np.zeros((6, 6), bool), solver=solver)).all()


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_multigrid_agrees_with_direct_solve_with_weights(implementation):
    rng = np.random.default_rng(1)
    z, n, mask = sphere_cap(70, 90)
    mask[30:40, 10:60] = False  # a slot through the middle
    noisy = n + 0.05 * rng.standard_normal(n.shape)
    weight = rng.uniform(0.0, 2.0, z.shape)
    weight[rng.random(z.shape) < 0.1] = 0.0
    a = integrate(noisy, mask, weight=weight, solver="direct")
    b = integrate(noisy, mask, weight=weight, implementation=implementation, tol=1e-10)
    np.testing.assert_allclose(b, a, atol=1e-6, equal_nan=True)


def test_weight_suppresses_corrupted_normals():
    rng = np.random.default_rng(2)
    z, n = paraboloid(48, 48)
    mask = np.ones(z.shape, bool)
    bad = rng.random(z.shape) < 0.15  # scattered outliers among good pixels
    corrupted = n.copy()
    corrupted[bad] = normals_of_height(rng.normal(0, 1, bad.sum()), rng.normal(0, 1, bad.sum()))
    weight = np.where(bad, 1e-3, 1.0)
    truth = remove_mean(z, mask)
    err_plain = np.abs(integrate(corrupted, mask) - truth).mean()
    err_weighted = np.abs(integrate(corrupted, mask, weight=weight) - truth).mean()
    assert err_weighted < 0.05 * err_plain


def test_float32_in_float32_out():
    _, n = paraboloid(16, 16)
    assert integrate(n.astype(np.float32)).dtype == np.float32
    assert integrate(n).dtype == np.float64
    assert frankot_chellappa(n.astype(np.float32)).dtype == np.float32


# --------------------------------------------------------------------------- perspective


@pytest.mark.parametrize("solver", ["direct", "multigrid"])
def test_perspective_depth_up_to_scale(solver):
    depth, n, k = perspective_scene()
    mask = np.ones(depth.shape, bool)
    mask[20:30, 30:45] = False  # a hole
    d = integrate(n, mask, intrinsics=k, solver=solver)
    assert np.isnan(d[~mask]).all()
    assert abs(np.mean(np.log(d[mask]))) < 1e-8  # geometric mean 1
    scale = np.median(depth[mask] / d[mask])
    rel = np.abs(scale * d[mask] - depth[mask]) / depth[mask]
    assert rel.max() < 2e-4
    # the orthographic reading of the same normals is visibly wrong in shape
    h = integrate(n, mask)
    assert np.isfinite(h[mask]).all()


def test_perspective_sphere_cap():
    # sphere of radius 1 centred 5 units in front of the camera
    f, size = 200.0, 81
    k = np.array([[f, 0, 40.0], [0, f, 40.0], [0, 0, 1.0]])
    v, u = np.mgrid[0:size, 0:size].astype(float)
    ray = np.stack([(u - 40) / f, -(v - 40) / f, -np.ones_like(u)], axis=-1)
    c = np.array([0.0, 0.0, -5.0])
    rr = np.sum(ray * ray, -1)
    b = np.sum(ray * c, -1)
    disc = b**2 - rr * (np.dot(c, c) - 1.0)
    mask = disc > 0.1 * disc.max()  # normals up to about 60 degrees from the axis
    t = (b - np.sqrt(np.clip(disc, 0, None))) / rr
    pts = t[..., None] * ray
    n = pts - c
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n[~mask] = np.nan
    d = integrate(n, mask, intrinsics=k)
    scale = np.median(t[mask] / d[mask])
    err = np.abs(scale * d[mask] - t[mask])  # units of a radius-1 sphere
    assert err.max() < 3e-3
    assert err.mean() < 3e-4


# --------------------------------------------------------------------------- Frankot-Chellappa


def test_frankot_chellappa_recovers_a_periodic_surface():
    h, w = 32, 48
    rows, cols = np.mgrid[0:h, 0:w].astype(float)
    a = 3.0
    z = a * np.sin(2 * np.pi * cols / w) * np.cos(2 * np.pi * 2 * rows / h)
    dz_dcol = a * 2 * np.pi / w * np.cos(2 * np.pi * cols / w) * np.cos(4 * np.pi * rows / h)
    dz_drow = -a * 4 * np.pi / h * np.sin(2 * np.pi * cols / w) * np.sin(4 * np.pi * rows / h)
    n = normals_of_height(dz_dcol, -dz_drow)  # dz/dy = -dz/drow
    out = frankot_chellappa(n)
    np.testing.assert_allclose(out, z - z.mean(), atol=1e-9)
    same = integrate(n, method="frankot_chellappa")
    np.testing.assert_allclose(same, out)


# --------------------------------------------------------------------------- errors


def test_input_errors():
    _, n = paraboloid(8, 8)
    with pytest.raises(ValueError, match=r"normals must have shape \(H, W, 3\); got \(8, 8, 2\)"):
        integrate(n[..., :2])
    with pytest.raises(ValueError, match="method must be one of 'poisson'"):
        integrate(n, method="fft")
    with pytest.raises(ValueError, match=r"mask must have shape \(8, 8\)"):
        integrate(n, np.ones((8, 7), bool))
    with pytest.raises(ValueError, match="weight must be finite and non-negative"):
        integrate(n, weight=-np.ones((8, 8)))
    with pytest.raises(ValueError, match=r"weight must have shape \(8, 8\)"):
        integrate(n, weight=np.ones((8, 9)))
    with pytest.raises(ValueError, match="intrinsics must have shape"):
        integrate(n, intrinsics=np.eye(2))
    with pytest.raises(ValueError, match="solver must be one of"):
        integrate(n, solver="amg")


# --------------------------------------------------------------------------- discontinuities


def test_adaptive_cuts_edges_of_a_broken_seam():
    # a seam of non-integrable gradients (what the integrator sees along a depth
    # discontinuity) through the upper half of a paraboloid
    rng = np.random.default_rng(3)
    z, n = paraboloid(48, 64)
    mask = np.ones(z.shape, bool)
    broken = n.copy()
    broken[:24, 30] = normals_of_height(rng.choice([-4.0, 4.0], 24), rng.normal(0, 2, 24))
    truth = remove_mean(z, mask)
    plain = integrate(broken, mask)
    adaptive, info = integrate(broken, mask, discontinuities="adaptive", return_info=True)
    err_plain = np.abs(plain - truth)
    err_adaptive = np.abs(adaptive - truth)
    assert np.median(err_adaptive) < 0.2 * np.median(err_plain)
    fx, _ = info["edge_factors"]
    assert fx[:24, 29:31].mean() < 0.05  # the seam's edges lost their weight
    assert np.median(fx[24:]) > 0.5  # the rest kept most of it


def test_adaptive_keeps_a_smooth_surface():
    z, n, mask = sphere_cap()
    h = integrate(n, mask, discontinuities="adaptive")
    assert np.abs(h - remove_mean(z, mask))[mask].max() < 0.1
