"""The face's distance from the near lights' falloff (``reconstruct.estimate_distance``)."""

from dataclasses import replace

import numpy as np
import pytest

from reconstruct import ebps_normals, estimate_distance


@pytest.mark.parametrize("initial", [1.5, 2.0])
def test_distance_is_where_the_residual_is_least(scene, initial):
    cal, near, (frames, truth, depth, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    est = estimate_distance(frames, cal, near, region, initial, stride=2)
    true_mean = float(np.exp(np.mean(np.log(depth[region]))))
    assert not est.at_bound
    # one distance for a curved surface: within a few per cent of its mean depth
    assert abs(est.distance_m / true_mean - 1) < 0.04
    # the residual curve it reports has its least value next to the estimate
    best = est.candidates_m[np.argmin(est.median_residual)]
    assert abs(np.log(best / est.distance_m)) < 0.05
    assert np.all(np.diff(est.candidates_m) > 0)
    # and the normals at that distance are better than at the first guess
    at_guess = ebps_normals(frames, cal, mask=region, near_lights=near, depth=initial)
    at_est = ebps_normals(frames, cal, mask=region, near_lights=near, depth=est.distance_m)
    ok = at_guess.valid & at_est.valid

    def err(n):
        return np.degrees(np.arccos(np.clip(np.sum(n[ok] * truth[ok], axis=1), -1, 1))).mean()

    assert err(at_est.normals) < err(at_guess.normals)


def test_minimum_outside_the_range_is_flagged(scene):
    cal, near, (frames, truth, _, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    est = estimate_distance(frames, cal, near, region, 3.0, log_span=(-0.1, 0.1))
    assert est.at_bound
    assert est.distance_m == pytest.approx(3.0 * np.exp(-0.1))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"initial_m": -1.0}, "initial_m must be a positive distance"),
        ({"log_span": (0.1, 0.2)}, "log_span must be"),
        ({"n_coarse": 2}, "n_coarse must be an integer >= 3"),
        ({"stride": 0}, "stride must be an integer >= 1"),
        ({"stride": 200}, "mask must hold at least 100 sampled pixels"),
    ],
)
def test_bad_arguments(scene, kwargs, message):
    cal, near, (frames, truth, _, hit) = scene
    args = {"initial_m": 2.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        estimate_distance(frames, cal, near, hit, **args)


def test_empty_mask_is_refused(scene):
    cal, near, (frames, _, _, hit) = scene
    with pytest.raises(ValueError, match="at least 100 sampled pixels .* got 0"):
        estimate_distance(frames, cal, near, np.zeros_like(hit), 2.0)


def test_compiled_scan_agrees_with_the_reference(scene):
    # the compiled scan against one brute-force numpy look-up per depth
    cal, near, (frames, truth, depth, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    args = (frames, cal, near, region, 2.0)
    fast = estimate_distance(*args, stride=3)
    ref = estimate_distance(*args, stride=3, implementation="numpy")
    np.testing.assert_allclose(fast.candidates_m, ref.candidates_m)
    # the start entries differ (seeded chart vs brute force) far from the minimum
    np.testing.assert_allclose(fast.median_residual, ref.median_residual, rtol=0.05, atol=2e-5)
    assert fast.distance_m == pytest.approx(ref.distance_m, rel=0.005)
    assert np.all(np.diff(fast.candidates_m) > 1e-6)  # no distance tried twice


def test_scan_does_the_pixel_kernels_look_up_at_each_depth(scene):
    cal, near, (frames, truth, _, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    near2 = replace(near, n_iter=2)
    depths = [1.8, 1.6, 2.1]
    expected = []
    for d in depths:
        res = ebps_normals(frames, cal, mask=region, near_lights=near2, depth=d)
        expected.append(float(np.median(res.residual[region & res.valid])))
    got = cal.table.median_residuals(
        frames.astype(np.float64),
        region,
        depths,
        dark=res.dark_threshold,
        min_lit=3,
        near=near2.kernel_params(None),
        rounds=2,
    )
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert len(set(np.round(got, 9))) == 3  # the depth matters


def test_bad_implementation_is_refused(scene):
    cal, near, (frames, _, _, hit) = scene
    with pytest.raises(ValueError, match="implementation must be one of"):
        estimate_distance(frames, cal, near, hit, 2.0, implementation="fortran")
