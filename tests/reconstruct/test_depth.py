"""The face's distance from the near lights' falloff (``reconstruct.estimate_distance``)."""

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
