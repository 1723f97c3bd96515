"""Biometric metrics against hand-computed tiny cases and scikit-learn's ROC."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import roc_curve

import recognition

# Three enrolled subjects A, B, C (one template each), one probe each, two strangers X, Y.
#            A     B     C
TINY = np.array(
    [
        [0.90, 0.30, 0.20],  # A1: own score 0.90, rank 1
        [0.30, 0.40, 0.10],  # B1: own score 0.40, rank 1
        [0.40, 0.70, 0.35],  # C1: own score 0.35, rank 3
        [0.45, 0.20, 0.10],  # X (not enrolled): top 0.45
        [0.20, 0.25, 0.15],  # Y (not enrolled): top 0.25
    ]
)
PROBES = np.array(["A", "B", "C", "X", "Y"])
GALLERY = np.array(["A", "B", "C"])


def test_tiny_cmc_and_ranks():
    ranks, mscore, top = recognition.mated_ranks(TINY, PROBES, GALLERY)
    np.testing.assert_array_equal(ranks, [1, 1, 3, 0, 0])
    np.testing.assert_allclose(mscore[:3], [0.9, 0.4, 0.35])
    assert np.all(np.isnan(mscore[3:]))
    np.testing.assert_allclose(top, [0.9, 0.4, 0.7, 0.45, 0.25])
    np.testing.assert_allclose(
        recognition.cmc(TINY, PROBES, GALLERY, max_rank=4), [2 / 3, 2 / 3, 1, 1]
    )


def test_tiny_fnir_at_fpir():
    ops = recognition.fnir_at_fpir(TINY, PROBES, GALLERY, fpir=(0.0, 0.5, 1.0))
    # FPIR 0: threshold just above X's 0.45, only A1 (0.90) is a hit.
    assert ops[0.0].miss_rate == pytest.approx(2 / 3)
    assert ops[0.0].false_rate == 0.0
    assert 0.45 < ops[0.0].threshold < 0.4500001
    # FPIR 0.5: one stranger may pass, threshold just above Y's 0.25: A1 and B1 hit.
    assert ops[0.5].miss_rate == pytest.approx(1 / 3)
    assert ops[0.5].false_rate == 0.5
    # FPIR 1: threshold at the lowest stranger score; C1 still misses at rank 1.
    assert ops[1.0].miss_rate == pytest.approx(1 / 3)
    # with a 3-long candidate list C1 (0.35 >= 0.25) is found too
    assert recognition.fnir_at_fpir(TINY, PROBES, GALLERY, 0.5, rank=3)[0.5].miss_rate == 0.0


def test_tiny_eer_and_pairs():
    mated, nonmated = recognition.pair_scores(TINY, PROBES, GALLERY)
    np.testing.assert_allclose(np.sort(mated), [0.35, 0.4, 0.9])
    assert nonmated.size == 12
    # t = 0.35: FMR 3/12, FNMR 0; t = 0.40: FMR 3/12, FNMR 1/3 -> crossing at 0.25
    assert recognition.eer(mated, nonmated) == pytest.approx(0.25)


def test_eer_interpolated_and_exact():
    # t=0.6: FMR 2/3, FNMR 1/2; t=0.7: FMR 1/3, FNMR 1/2 -> halfway: 0.5
    assert recognition.eer([0.5, 0.9], [0.1, 0.6, 0.7]) == pytest.approx(0.5)
    # separable scores: EER 0
    assert recognition.eer([0.8, 0.9], [0.1, 0.2]) == 0.0
    # identical distributions: EER 0.5
    assert recognition.eer([0.5, 0.5], [0.5, 0.5]) == pytest.approx(0.5)


def test_roc_matches_sklearn_on_random_scores():
    rng = np.random.default_rng(3)
    mated = np.round(rng.normal(1.0, 1.0, 300), 2)  # rounding makes ties
    nonmated = np.round(rng.normal(0.0, 1.0, 700), 2)
    fmr, tmr, thr = recognition.roc(mated, nonmated)
    y = np.r_[np.ones(mated.size), np.zeros(nonmated.size)]
    fpr_s, tpr_s, thr_s = roc_curve(y, np.r_[mated, nonmated], drop_intermediate=False)
    np.testing.assert_allclose(thr[1:], thr_s[1:])
    np.testing.assert_allclose(fmr, fpr_s)
    np.testing.assert_allclose(tmr, tpr_s)
    fmr_d, fnmr_d, thr_d = recognition.det(mated, nonmated)
    np.testing.assert_allclose(fnmr_d, 1 - tmr[::-1])
    assert np.all(np.diff(fmr_d) <= 0) and np.all(np.diff(fnmr_d) >= 0)
    # the EER lies between FMR and FNMR where they cross
    e = recognition.eer(mated, nonmated)
    i = np.argmin(np.abs(fmr_d - fnmr_d))
    assert min(fmr_d[i], fnmr_d[i]) - 0.01 <= e <= max(fmr_d[i], fnmr_d[i]) + 0.01


def test_threshold_at_fmr_never_exceeds_target():
    rng = np.random.default_rng(0)
    nonmated = rng.normal(size=2000)
    mated = rng.normal(3.0, 1.0, size=500)
    for target in (0.1, 0.01, 0.001, 0.0):
        op = recognition.threshold_at_fmr(mated, nonmated, target)
        assert op.false_rate <= target
        assert op.false_rate == np.mean(nonmated >= op.threshold)
        assert op.miss_rate == np.mean(mated < op.threshold)
        # one step lower and the target is exceeded (the threshold is the smallest one)
        lower = np.max(nonmated[nonmated < op.threshold])
        assert np.mean(nonmated >= lower) > target
    assert recognition.threshold_at_fmr(mated, nonmated, 0.01).resolved
    assert not recognition.threshold_at_fmr(mated, nonmated, 1e-4).resolved
    ops = recognition.fnmr_at_fmr(mated, nonmated, (1e-2, 1e-3))
    assert set(ops) == {0.01, 0.001}
    assert ops[0.001].miss_rate >= ops[0.01].miss_rate


def test_ties_count_against_the_system():
    s = np.full((2, 3), 0.5)
    ranks, _, _ = recognition.mated_ranks(s, ["a", "b"], ["a", "b", "c"])
    np.testing.assert_array_equal(ranks, [3, 3])
    np.testing.assert_allclose(recognition.cmc(s, ["a", "b"], ["a", "b", "c"], 3), [0, 0, 1])


def test_several_templates_per_subject_use_the_best():
    s = np.array([[0.1, 0.8, 0.5], [0.9, 0.2, 0.95]])
    ranks, mscore, _ = recognition.mated_ranks(s, ["a", "b"], ["a", "a", "b"])
    np.testing.assert_array_equal(ranks, [1, 1])
    np.testing.assert_allclose(mscore, [0.8, 0.95])


def test_fta():
    assert recognition.fta([True, True, False, True]) == 0.25
    assert recognition.fta([1, 1]) == 0.0
    assert np.isnan(recognition.fta([]))
    with pytest.raises(ValueError, match="acquired must be boolean"):
        recognition.fta([0.5, 1])


def test_bootstrap_ci_contains_estimate():
    rng = np.random.default_rng(1)
    n_sub = 40
    gallery = np.arange(n_sub)
    probes = np.r_[np.repeat(gallery, 2), np.arange(100, 120)]
    s = rng.normal(size=(probes.size, n_sub))
    mated = probes < 100
    s[np.flatnonzero(mated), probes[mated]] += 2.5
    ci = recognition.bootstrap_ci(
        lambda a, b, c: recognition.cmc(a, b, c, 1)[0], s, probes, gallery, n_boot=200, seed=0
    )
    assert ci.low <= ci.estimate <= ci.high
    assert ci.high - ci.low > 0
    assert ci.estimate == recognition.cmc(s, probes, gallery, 1)[0]
    again = recognition.bootstrap_ci(
        lambda a, b, c: recognition.cmc(a, b, c, 1)[0], s, probes, gallery, n_boot=200, seed=0
    )
    assert again == ci  # deterministic for a seed
    report = recognition.evaluate_scores(s, probes, gallery, n_boot=100, seed=0)
    lo, hi = report["ci"]["eer"]
    assert lo <= report["eer"] <= hi
    assert report["n_nonmated_probes"] == 20
    assert set(report["fnir_at_fpir"]) == {"0.1", "0.01", "0.003"}
    assert set(report["fnmr_at_fmr"]) == {"0.01", "0.001"}
    assert len(report["cmc"]) == 20


def test_input_errors():
    with pytest.raises(ValueError, match=r"probe_ids must have shape \(5,\)"):
        recognition.cmc(TINY, PROBES[:4], GALLERY)
    with pytest.raises(ValueError, match=r"gallery_ids must have shape \(3,\)"):
        recognition.cmc(TINY, PROBES, GALLERY[:2])
    with pytest.raises(ValueError, match="no mated probe"):
        recognition.cmc(TINY[3:], PROBES[3:], GALLERY)
    with pytest.raises(ValueError, match="no non-mated probe"):
        recognition.fnir_at_fpir(TINY[:3], PROBES[:3], GALLERY)
    with pytest.raises(ValueError, match="score_matrix must be finite"):
        recognition.cmc(np.full((1, 1), np.nan), ["a"], ["a"])
    with pytest.raises(ValueError, match=r"fmr must be in \[0, 1\]"):
        recognition.threshold_at_fmr([1.0], [0.0], 2.0)
    with pytest.raises(ValueError, match="need mated and non-mated scores"):
        recognition.eer([], [0.1])


def test_disjointness_refusal():
    recognition.check_disjoint_subjects(["a", "b"], ["c", "d"])
    with pytest.raises(ValueError, match=r"must be disjoint .*; 2 appear in both: 'b', 'c'"):
        recognition.check_disjoint_subjects(["a", "b", "c"], ["b", "c", "d"])
    with pytest.raises(ValueError, match=r"7 appear in both: 0, 1, 2, 3, 4 and 2 more"):
        recognition.check_disjoint_subjects(np.arange(10), np.arange(7))
