"""Matchers: estimator conventions, identify/verify, and the within-person-scatter metric."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from recognition import (
    MATCHER_NAMES,
    CosineMatcher,
    EuclideanMatcher,
    WithinScatterMatcher,
    cmc,
    eer,
    fit_matchers,
    make_matcher,
    pair_scores,
    threshold_at_fmr,
)


def _population(rng, n_people, n_sessions, noise_std):
    """People ~ N(0, I); captures add within-person noise of per-dimension ``noise_std``."""
    d = noise_std.size
    ident = rng.normal(size=(n_people, d))
    X = (
        np.repeat(ident, n_sessions, axis=0)
        + rng.normal(size=(n_people * n_sessions, d)) * noise_std
    )
    y = np.repeat(np.arange(n_people), n_sessions)
    return X, y


def _anisotropic(seed=0):
    rng = np.random.default_rng(seed)
    noise = np.full(30, 0.15)
    noise[:6] = 2.5  # six directions where a person's captures vary a lot
    train = _population(rng, 80, 4, noise)
    test = _population(rng, 60, 2, noise)
    return train, test


@pytest.mark.parametrize("matcher", [EuclideanMatcher(), CosineMatcher(), WithinScatterMatcher()])
def test_estimator_conventions(matcher):
    (Xtr, ytr), (Xte, yte) = _anisotropic()
    m = clone(matcher)
    with pytest.raises(NotFittedError):
        m.score(Xte[:2], Xte[:3])
    assert m.fit(Xtr, ytr) is m
    assert m.n_features_in_ == Xtr.shape[1]
    s = m.score(Xte[:4], Xte[:7])
    assert s.shape == (4, 7)
    # a vector is most similar to itself
    self_s = m.score(Xte[:5], Xte[:5])
    assert np.all(np.argmax(self_s, axis=1) == np.arange(5))
    with pytest.raises(ValueError, match="probe_X must have 30 features per row; got 29"):
        m.score(Xte[:2, :29], Xte[:3])
    # state round trip gives identical scores
    again = type(m).from_state(m.get_state())
    np.testing.assert_array_equal(again.score(Xte[:4], Xte[:7]), s)


def test_within_scatter_beats_euclidean_on_anisotropic_noise():
    (Xtr, ytr), (Xte, yte) = _anisotropic()
    gal, prb = Xte[0::2], Xte[1::2]
    gid, pid = yte[0::2], yte[1::2]
    r1 = {}
    e = {}
    for name, m in {
        "euclidean": EuclideanMatcher(),
        "cosine": CosineMatcher(),
        "within": WithinScatterMatcher(shrinkage=0.0),
    }.items():
        s = m.fit(Xtr, ytr).score(prb, gal)
        r1[name] = cmc(s, pid, gid, 1)[0]
        e[name] = eer(*pair_scores(s, pid, gid))
    assert r1["within"] >= 0.95
    assert r1["euclidean"] <= 0.6
    assert r1["within"] > r1["euclidean"] + 0.3
    assert e["within"] < 0.5 * e["euclidean"]


def test_within_scatter_group_weights():
    rng = np.random.default_rng(4)
    # group "normals" carries identity, group "albedo" is pure noise
    n_people, n_s = 50, 3
    ident = rng.normal(size=(n_people, 8))
    X = np.concatenate(
        [
            np.repeat(ident, n_s, 0) + 0.3 * rng.normal(size=(n_people * n_s, 8)),
            rng.normal(size=(n_people * n_s, 8)),
        ],
        axis=1,
    )
    y = np.repeat(np.arange(n_people), n_s)
    groups = ["normals"] * 8 + ["albedo"] * 8
    good = WithinScatterMatcher(groups=groups, weights={"normals": 1.0, "albedo": 0.0})
    bad = WithinScatterMatcher(groups=groups, weights={"normals": 0.0, "albedo": 1.0})
    default = WithinScatterMatcher(groups=groups).fit(X, y)
    np.testing.assert_allclose(default.group_weights_, [0.7, 0.3])
    rates = []
    for m in (good, bad):
        s = m.fit(X, y).score(X[1::n_s], X[0::n_s])
        rates.append(cmc(s, y[1::n_s], y[0::n_s], 1)[0])
    assert rates[0] > 0.9 and rates[1] < 0.2
    # scores of the combined metric are in [-1, 1]
    s = default.score(X[:10], X[10:30])
    assert np.all(np.abs(s) <= 1 + 1e-9)


def test_within_scatter_input_errors():
    X = np.random.default_rng(0).normal(size=(6, 4))
    with pytest.raises(ValueError, match="at least two samples"):
        WithinScatterMatcher().fit(X, np.arange(6))
    with pytest.raises(ValueError, match=r"train_y must have shape \(6,\)"):
        WithinScatterMatcher().fit(X, np.arange(5))
    with pytest.raises(ValueError, match="groups must have one label per feature"):
        WithinScatterMatcher(groups=["a"] * 3).fit(X, [0, 0, 1, 1, 2, 2])
    with pytest.raises(ValueError, match="missing"):
        WithinScatterMatcher(groups=["normals"] * 2 + ["x"] * 2).fit(X, [0, 0, 1, 1, 2, 2])


def test_identify_ranking_and_verify_threshold():
    (Xtr, ytr), (Xte, yte) = _anisotropic(seed=2)
    m = WithinScatterMatcher().fit(Xtr, ytr)
    gal, gid = Xte[0::2], np.array([f"s{i}" for i in yte[0::2]])
    prb, pid = Xte[1::2], np.array([f"s{i}" for i in yte[1::2]])
    s = m.score(prb, gal)
    mated, nonmated = pair_scores(s, pid, gid)
    op = threshold_at_fmr(mated, nonmated, 0.01)
    res = m.identify(prb, gal, gid, top_k=5, threshold=op.threshold)
    assert len(res) == prb.shape[0]
    for r, row in zip(res, s, strict=True):
        assert [c.rank for c in r.candidates] == [1, 2, 3, 4, 5]
        scores = [c.score for c in r.candidates]
        assert scores == sorted(scores, reverse=True)
        assert scores[0] == pytest.approx(row.max())
        assert r.known == (scores[0] >= op.threshold)
    hits = np.mean([r.subject == p for r, p in zip(res, pid, strict=True)])
    assert hits > 0.9
    # a subject with two gallery templates appears once, with its best score
    two = m.identify(prb[:1], np.r_[gal[:1], gal[:1] + 0.01, gal[1:3]], ["a", "a", "b", "c"], 10)
    assert [c.subject for c in two[0].candidates].count("a") == 1
    assert len(two[0].candidates) == 3
    # verification at the stored threshold: FMR on the non-mated pairs stays at target
    scores, accepted = m.verify(prb[0], gal[1:], op.threshold)
    assert scores.shape == (1,) and accepted.dtype == bool
    acc = [m.verify(p, g, op.threshold)[1][0] for p in prb[:20] for g in gal[:20]]
    assert np.mean(acc) < 0.2
    with pytest.raises(ValueError, match=r"gallery_ids must have shape \(60,\)"):
        m.identify(prb, gal, gid[:3])


def test_make_and_fit_matchers():
    (Xtr, ytr), _ = _anisotropic()
    ms = fit_matchers(Xtr, ytr)
    assert list(ms) == list(MATCHER_NAMES)
    assert isinstance(ms["within_scatter"], WithinScatterMatcher)
    assert all(hasattr(m, "n_features_in_") for m in ms.values())
    with pytest.raises(ValueError, match="matcher must be one of 'euclidean', 'cosine'"):
        make_matcher("manhattan")
