"""Score calibration against distributions whose tail is known in closed form."""

import numpy as np
import pytest
from scipy import optimize, stats

from recognition import (
    ImpostorTailCalibration,
    ThresholdSupport,
    bootstrap_threshold,
    nonmated_pairs,
    smallest_supported_fmr,
)


@pytest.mark.parametrize(
    "dist",
    [stats.norm(0.0, 0.1), stats.beta(4, 12), stats.logistic(0.1, 0.05)],
    ids=["normal", "beta", "logistic"],
)
def test_estimated_fmr_follows_the_true_survival_function(dist):
    rng = np.random.default_rng(3)
    scores = dist.rvs(size=200_000, random_state=rng)
    cal = ImpostorTailCalibration().fit(scores)
    # in the body, and in the tail beyond the last few hundred samples
    for fmr in (0.2, 0.05, 1e-2, 1e-3, 1e-4):
        s = dist.isf(fmr)
        est = float(cal.fmr(s))
        # 1e-4 of 200,000 is 20 scores: a factor exp(0.5) is three standard errors
        assert abs(np.log(est / fmr)) < (0.5 if fmr < 1e-3 else 0.25), (fmr, est)
        assert cal.threshold_at(fmr) == pytest.approx(s, abs=0.15 * dist.std())


def test_fmr_decreases_with_the_score():
    rng = np.random.default_rng(0)
    cal = ImpostorTailCalibration().fit(rng.normal(size=5000))
    grid = np.linspace(-4, 6, 500)
    f = cal.fmr(grid)
    assert np.all(np.diff(f) <= 1e-15)
    assert f[0] == pytest.approx(1.0) and f[-1] < 1e-4


def test_a_target_below_three_over_n_is_refused():
    rng = np.random.default_rng(1)
    cal = ImpostorTailCalibration().fit(rng.normal(size=3000))
    assert cal.smallest_supported_fmr_ == pytest.approx(1e-3)
    cal.threshold_at(1e-3)
    with pytest.raises(ValueError, match=r"target FMR 0\.0001 .* 3000 non-mated"):
        cal.threshold_at(1e-4)
    assert smallest_supported_fmr(0) == float("inf")


def test_state_round_trip_gives_the_same_estimates():
    rng = np.random.default_rng(2)
    cal = ImpostorTailCalibration(tail_fraction=0.1).fit(rng.gamma(2.0, size=4000))
    back = ImpostorTailCalibration.from_state(cal.get_state())
    s = np.linspace(0, 15, 50)
    np.testing.assert_allclose(back.fmr(s), cal.fmr(s))
    assert back.threshold_at(0.01) == cal.threshold_at(0.01)
    state = cal.get_state()
    state["quantile_scores"] = state["quantile_scores"][::-1]
    with pytest.raises(ValueError, match="not monotone"):
        ImpostorTailCalibration.from_state(state)


def test_too_few_or_bad_scores_are_refused():
    with pytest.raises(ValueError, match="at least 200 scores"):
        ImpostorTailCalibration().fit(np.arange(150.0))
    with pytest.raises(ValueError, match="finite"):
        ImpostorTailCalibration().fit([0.0, np.nan] * 200)
    with pytest.raises(ValueError, match="distinct values"):
        ImpostorTailCalibration().fit(np.r_[np.zeros(995), np.ones(5)])


def _people_scores(n_people, per_person, rng):
    """All-against-all scores: a person effect makes comparisons of one person correlated."""
    labels = np.repeat(np.arange(n_people), per_person)
    effect = rng.normal(0, 0.05, size=n_people)[labels]
    n = labels.size
    s = rng.normal(0.0, 0.1, size=(n, n)) + effect[:, None] + effect[None, :]
    s = (s + s.T) / 2
    same = labels[:, None] == labels[None, :]
    s[same] += 0.8
    return s, labels


def _conditional_threshold(effects, fmr):
    """The exact threshold given the people's realised effects (a mixture of normals)."""
    iu = np.triu_indices(effects.size, k=1)
    means = effects[iu[0]] + effects[iu[1]]
    return optimize.brentq(lambda t: np.mean(stats.norm.sf(t, means, np.sqrt(0.005))) - fmr, 0, 1)


def test_bootstrap_threshold_and_interval_match_the_analytic_spread():
    estimates, truths, half_widths = [], [], []
    for seed in range(5):
        rng = np.random.default_rng(seed)
        s, labels = _people_scores(120, 3, rng)
        effects = np.random.default_rng(seed).normal(0, 0.05, size=120)
        support = bootstrap_threshold(s, labels, 1e-3, n_boot=30, seed=1)
        assert support.interval.low < support.threshold < support.interval.high
        estimates.append(support.threshold)
        truths.append(_conditional_threshold(effects, 1e-3))
        half_widths.append((support.interval.high - support.interval.low) / 2)
    # the estimate is close to the threshold of the people actually drawn ...
    np.testing.assert_allclose(estimates, truths, atol=0.3 * np.mean(half_widths))
    # ... and the interval as wide as the spread of thresholds between populations (the
    # population threshold of N(0, 0.1) non-mated scores is norm.isf(1e-3) * 0.1)
    spread = np.std(np.asarray(truths) - stats.norm(0, 0.1).isf(1e-3)) + abs(
        np.mean(truths) - stats.norm(0, 0.1).isf(1e-3)
    )
    assert 0.4 < np.mean(half_widths) / 1.96 / spread < 2.5
    mated, nonmated = nonmated_pairs(s, labels)
    assert support.n_nonmated == nonmated.size == 360 * 359 // 2 - 120 * 3
    assert support.n_mated == mated.size == 120 * 3
    assert support.fnmr == pytest.approx(np.mean(mated < support.threshold))
    back = ThresholdSupport.from_dict(support.to_dict())
    assert back.threshold == support.threshold
    assert back.calibration.threshold_at(1e-3) == pytest.approx(support.threshold)


def test_bootstrap_refuses_a_target_the_pairs_cannot_support():
    rng = np.random.default_rng(6)
    s, labels = _people_scores(10, 2, rng)  # 180 non-mated pairs
    with pytest.raises(ValueError, match="180 non-mated comparisons"):
        bootstrap_threshold(s, labels, 1e-3, n_boot=5)


def test_the_written_out_pareto_functions_are_scipys():
    from recognition._score_calibration import _pareto_isf, _pareto_sf

    x = np.linspace(0, 3, 31)
    for shape in (-0.4, -1e-13, 0.0, 0.3):
        np.testing.assert_allclose(
            _pareto_sf(x, shape, 0.7), stats.genpareto.sf(x, shape, scale=0.7), atol=1e-12
        )
        for q in (0.5, 1e-3):
            assert _pareto_isf(q, shape, 0.7) == pytest.approx(
                stats.genpareto.isf(q, shape, scale=0.7)
            )
