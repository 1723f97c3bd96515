"""PCA shape model on an image grid: rasterisation, plane-free ridge fit, harmonic fill."""

import numpy as np
import pytest

from recognition import fill_harmonic, fit_model_height, model_height_basis, scale_tilt

# a square of two triangles covering a 4 x 5 grid, height z = 1 + 0.5 x - 0.25 y (model units)
SQUARE = np.array([[-1.0, -1.0, 0.0], [4.0, -1.0, 0.0], [4.0, 4.0, 0.0], [-1.0, 4.0, 0.0]])
TRIS = np.array([[0, 1, 2], [0, 2, 3]])


def _plane_mesh():
    mean = SQUARE.copy()
    mean[:, 2] = 1 + 0.5 * mean[:, 0] - 0.25 * mean[:, 1]
    basis = np.zeros((4, 3, 2))
    basis[:, 2, 0] = 1.0  # a lift of the whole square
    basis[1, 2, 1] = 1.0  # a lift of one corner
    basis[:, 0, 1] = 5.0  # in-plane motion, ignored
    return mean, basis


def test_rasterised_plane_is_exact_at_pixel_centres():
    mean, basis = _plane_mesh()
    # column = x, row = 3 - y: the grid's pixel (r, c) sees the model point (c, 3 - r)
    mh, bh = model_height_basis(mean, basis, [4.0, 1.0], TRIS, (4, 5), scale=1.0, center=(0, 3))
    rows, cols = np.mgrid[:4, :5]
    np.testing.assert_allclose(mh, 1 + 0.5 * cols - 0.25 * (3 - rows), atol=1e-12)
    np.testing.assert_allclose(bh[..., 0], 2.0)  # unit basis times the standard deviation 2
    assert np.all((bh[..., 1] >= 0) & (bh[..., 1] <= 1)) and bh[..., 1].max() > 0.5


def test_scale_applies_to_the_height_too():
    mean, basis = _plane_mesh()
    one, _ = model_height_basis(mean, basis, [1.0, 1.0], TRIS, (4, 5), scale=1.0, center=(0, 3))
    two, _ = model_height_basis(mean, basis, [1.0, 1.0], TRIS, (8, 10), scale=2.0, center=(0, 6))
    np.testing.assert_allclose(two[::2, ::2], 2 * one, atol=1e-12)


def test_the_front_most_triangle_wins_and_uncovered_pixels_are_nan():
    near = np.array([[0.0, 0.0, 5.0], [2.0, 0.0, 5.0], [0.0, 2.0, 5.0]])
    far = near.copy()
    far[:, 2] = -5.0
    mean = np.concatenate([far, near])
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    mh, bh = model_height_basis(
        mean, np.zeros((6, 3, 1)), [1.0], tris, (4, 4), scale=1.0, center=(0, 3)
    )
    covered = np.isfinite(mh)
    assert covered[3, 0] and covered[1, 0] and not covered[0, 3]  # (x, y) = (3, 3) is outside
    np.testing.assert_allclose(mh[covered], 5.0)
    assert np.all(np.isnan(bh[~covered]))


def test_model_basis_rejects_bad_input():
    mean, basis = _plane_mesh()
    with pytest.raises(ValueError, match="basis must have shape"):
        model_height_basis(mean, basis[:3], [1.0, 1.0], TRIS, (4, 5), scale=1.0, center=(0, 3))
    with pytest.raises(ValueError, match="triangles must index"):
        model_height_basis(mean, basis, [1, 1], TRIS + 2, (4, 5), scale=1.0, center=(0, 3))
    with pytest.raises(ValueError, match="scale must be a positive"):
        model_height_basis(mean, basis, [1.0, 1.0], TRIS, (4, 5), scale=0.0, center=(0, 3))
    with pytest.raises(ValueError, match="variances must be non-negative"):
        model_height_basis(mean, basis, [1.0, -1.0], TRIS, (4, 5), scale=1.0, center=(0, 3))


def _random_model(rng, shape=(12, 10), k=4):
    rows, cols = np.mgrid[: shape[0], : shape[1]]
    mean_height = -0.05 * ((rows - 6) ** 2 + (cols - 5) ** 2)
    basis_height = np.stack(
        [np.sin((i + 1) * rows / 3.0) * np.cos((i + 2) * cols / 4.0) for i in range(k)], axis=-1
    )
    return mean_height, basis_height + 0.1 * rng.normal(size=basis_height.shape), rows, cols


def test_fit_recovers_coefficients_whatever_the_plane():
    rng = np.random.default_rng(1)
    mh, bh, rows, cols = _random_model(rng)
    c = np.array([1.0, -0.5, 0.25, 2.0])
    height = mh + bh @ c
    fitted, coef = fit_model_height(height, mh, bh, reg=0.0)
    np.testing.assert_allclose(coef, c, atol=1e-9)
    np.testing.assert_allclose(fitted, height, atol=1e-9)
    tilted = height + 3.0 - 0.4 * rows + 0.7 * cols  # offset and tilt do not drive the shape
    _, coef_t = fit_model_height(tilted, mh, bh, reg=0.0)
    np.testing.assert_allclose(coef_t, c, atol=1e-9)


def test_ridge_shrinks_toward_the_mean_face_and_nans_are_skipped():
    rng = np.random.default_rng(2)
    mh, bh, _, _ = _random_model(rng)
    height = mh + bh @ np.array([1.0, 1.0, 1.0, 1.0]) + 0.05 * rng.normal(size=mh.shape)
    height[0, :3] = np.nan
    norms = [np.linalg.norm(fit_model_height(height, mh, bh, reg=r)[1]) for r in (0, 10, 1e6)]
    assert norms[0] > norms[1] > norms[2] and norms[2] < 1e-3
    fitted, _ = fit_model_height(height, mh, bh, reg=10.0)
    assert np.all(np.isfinite(fitted))  # the fit covers the model, not just the measured pixels
    with pytest.raises(ValueError, match="reg must be a non-negative"):
        fit_model_height(height, mh, bh, reg=-1.0)
    with pytest.raises(ValueError, match="basis_height must have shape"):
        fit_model_height(height, mh, bh[1:], reg=1.0)


def test_harmonic_fill_keeps_known_values_and_is_exact_on_a_linear_ramp():
    rows, cols = np.mgrid[:6, :7]
    ramp = 2.0 * cols + 1.0
    holes = ramp.copy()
    holes[2:4, 2:5] = np.nan  # inside: the ramp is harmonic, so the fill is exact
    np.testing.assert_allclose(fill_harmonic(holes), ramp, atol=1e-9)
    corner = ramp.copy()
    corner[0, 0] = np.nan  # at a border, the natural boundary condition averages neighbours
    out = fill_harmonic(corner)
    assert out[0, 0] == pytest.approx((ramp[0, 1] + ramp[1, 0]) / 2)
    with pytest.raises(ValueError, match="no finite value"):
        fill_harmonic(np.full((3, 3), np.nan))


def test_scale_tilt_scales_only_the_plane_slopes():
    rows, cols = np.mgrid[:9, :8]
    bump = np.exp(-((rows - 4) ** 2 + (cols - 3.5) ** 2) / 4.0)  # symmetric: no slope of its own
    height = bump + 3.0 - 0.4 * rows + 0.3 * cols
    level = scale_tilt(height, column=0.0)
    np.testing.assert_allclose(level, bump + 3.0 - 0.4 * rows + 0.3 * 3.5, atol=1e-9)
    np.testing.assert_allclose(scale_tilt(height), height, atol=1e-12)
    half = scale_tilt(height, column=0.5, row=0.0)
    np.testing.assert_allclose(half, bump + 3.0 - 0.4 * 4 + 0.15 * cols + 0.15 * 3.5, atol=1e-9)


def test_scale_tilt_fits_the_mask_and_keeps_nans():
    rows, cols = np.mgrid[:6, :7]
    height = 2.0 * cols + 0.5 * rows
    height[0, 0] = np.nan
    mask = cols < 5  # the fit sees the plane on part of the grid, the slope applies everywhere
    out = scale_tilt(height, column=0.0, mask=mask)
    assert np.isnan(out[0, 0])
    col_0 = cols[mask & np.isfinite(height)].mean()
    expected = 2.0 * col_0 + 0.5 * rows
    np.testing.assert_allclose(out[1:], expected[1:], atol=1e-9)
    with pytest.raises(ValueError, match="at least 3 finite pixels"):
        scale_tilt(np.full((3, 3), np.nan), column=0.0)
    with pytest.raises(ValueError, match="column must be a finite number"):
        scale_tilt(height, column=np.nan)
