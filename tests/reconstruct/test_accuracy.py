import numpy as np
import pytest

from reconstruct import (
    align_height,
    angular_error,
    angular_error_stats,
    height_error_map,
    height_error_stats,
    integrate,
)


def _tilted(normals, angle_deg):
    """Rotate every normal by ``angle_deg`` about the x axis."""
    a = np.radians(angle_deg)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return normals @ rot.T


def test_angular_error_known_angles_and_nan():
    z = np.array([0.0, 0.0, 1.0])
    pairs = np.array([z, z, z, z])
    other = np.array(
        [z, [0, np.sin(np.radians(30)), np.cos(np.radians(30))], [1, 0, 0], [np.nan, 0, 1]]
    )
    err = angular_error(other * 3.0, pairs)  # lengths do not matter
    assert err[:3] == pytest.approx([0.0, 30.0, 90.0], abs=1e-9)
    assert np.isnan(err[3])
    # accurate for tiny angles, where arccos of the dot product is not
    tiny = _tilted(z[None], 1e-6)
    assert angular_error(tiny, z[None])[0] == pytest.approx(1e-6, rel=1e-6)


def test_angular_error_stats_on_a_map_with_known_errors():
    h, w = 10, 20
    truth = np.zeros((h, w, 3))
    truth[..., 2] = 1.0
    est = truth.copy()
    # left half 2 deg, right half 15 deg; one missing pixel
    est[:, :10] = _tilted(truth[:, :10], 2.0)
    est[:, 10:] = _tilted(truth[:, 10:], 15.0)
    est[0, 0] = np.nan
    stats = angular_error_stats(est, truth)
    assert stats["pixels"] == h * w - 1 and stats["missing"] == 1
    n_small, n_big = 99, 100
    assert stats["mean_deg"] == pytest.approx((2 * n_small + 15 * n_big) / 199)
    assert stats["median_deg"] == pytest.approx(15.0)
    assert stats["under_deg"] == pytest.approx({"5": 99 / 199, "10": 99 / 199, "20": 1.0})
    mask = np.zeros((h, w), bool)
    mask[:, :10] = True
    left = angular_error_stats(est, truth, mask, thresholds=(1, 3))
    assert left["mean_deg"] == pytest.approx(2.0) and left["under_deg"] == {"1": 0.0, "3": 1.0}
    empty = angular_error_stats(est, truth, np.zeros((h, w), bool))
    assert empty["pixels"] == 0 and np.isnan(empty["mean_deg"])


def test_angular_error_checks_inputs():
    with pytest.raises(ValueError, match=r"estimate must have shape \(\.\.\., 3\)"):
        angular_error(np.zeros((4, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="truth must have the same shape as estimate"):
        angular_error(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ValueError, match="thresholds must be positive"):
        angular_error_stats(np.ones((2, 2, 3)), np.ones((2, 2, 3)), thresholds=(0,))
    with pytest.raises(ValueError, match=r"mask must have shape \(2, 2\)"):
        angular_error_stats(np.ones((2, 2, 3)), np.ones((2, 2, 3)), np.ones((3, 3), bool))


def test_offset_removal_per_component():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(8, 9))
    mask = np.ones((8, 9), bool)
    mask[:, 4] = False  # two components
    est = truth.copy()
    est[:, :4] += 5.0
    est[:, 5:] -= 2.0
    # one offset for all leaves the difference of the two components
    whole = height_error_stats(est, truth, mask)
    assert whole["rmse"] == pytest.approx(3.5) and whole["pixels"] == 64
    per = height_error_stats(est, truth, mask, per_component=True)
    assert per["rmse"] == pytest.approx(0.0, abs=1e-12)
    err = height_error_map(est, truth, mask, per_component=True)
    assert np.isnan(err[:, 4]).all() and np.nanmax(np.abs(err)) < 1e-12
    noisy = est + rng.normal(scale=0.1, size=est.shape)
    stats = height_error_stats(noisy, truth, mask, per_component=True)
    noise = noisy - est
    left, right = noise[:, :4].ravel(), noise[:, 5:].ravel()
    # the per-component mean of the noise is what the offset absorbs
    expect = np.concatenate([left - left.mean(), right - right.mean()])
    assert stats["rmse"] == pytest.approx(np.sqrt(np.mean(expect**2)), rel=1e-6)
    none = height_error_stats(est, truth, mask, remove="none")
    assert none["mean_abs"] == pytest.approx((5 * 32 + 2 * 32) / 64)


def test_scale_removal_by_median_ratio():
    truth = np.linspace(1.0, 2.0, 30).reshape(5, 6)
    est = 0.25 * truth
    est[0, 0] = np.nan
    aligned, compared = align_height(est, truth, remove="scale")
    assert compared.sum() == 29 and np.isnan(aligned[0, 0])
    np.testing.assert_allclose(aligned[compared], truth[compared])
    with pytest.raises(ValueError, match="height must be non-zero"):
        align_height(np.zeros((2, 2)), np.ones((2, 2)), remove="scale")
    with pytest.raises(ValueError, match="remove must be one of 'offset', 'scale', 'none'"):
        align_height(est, truth, remove="mean")
    with pytest.raises(ValueError, match=r"truth must have the same shape as height \(5, 6\)"):
        align_height(est, truth[:4])


def test_integrated_paraboloid_matches_after_offset_removal():
    # analytic ground truth: z = -(x^2 + y^2) / 40 on a disc, integrated back from normals
    h, w = 41, 41
    rows, cols = np.mgrid[0:h, 0:w].astype(float)
    x, y = cols - 20, -(rows - 20)
    z = -(x**2 + y**2) / 40.0
    n = np.stack([x / 20.0, y / 20.0, np.ones_like(z)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    mask = x**2 + y**2 < 18**2
    height = integrate(n, mask, solver="direct")
    raw = height_error_stats(height + 7.0, z, mask, remove="none")
    fixed = height_error_stats(height + 7.0, z, mask)
    assert raw["rmse"] > 5.0
    assert fixed["rmse"] < 0.05 * np.ptp(z[mask])
