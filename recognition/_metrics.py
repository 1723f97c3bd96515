"""Biometric performance metrics: identification (CMC, FNIR/FPIR) and verification (FMR/FNMR).

Names follow ISO/IEC 19795-1 for verification and acquisition (FMR, FNMR, FTA) and the
NIST Face Recognition Technology Evaluation (FRTE) for identification (FNIR, FPIR).

Conventions used everywhere in this module
------------------------------------------
- Scores are similarities: higher means more alike. A comparison is a *match* at
  threshold ``t`` when ``score >= t``.
- A score matrix has shape (n_probes, n_gallery); ``probe_ids`` and ``gallery_ids`` give
  the subject of each row and column. A subject may own several gallery columns; for
  identification the subject's score is its best column (the candidate list is a list of
  subjects, not of templates).
- A probe is *mated* when its subject is in the gallery, *non-mated* otherwise.
- Ties are counted against the system (pessimistic): in a candidate list a mated subject
  tied with a non-mated one is ranked behind it, so random or constant scores never look
  better than they are.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from _checks import check_array

# --------------------------------------------------------------------------- checks


def _check_scores(name, scores) -> np.ndarray:
    arr = check_array(name, scores, ndim=1, dtype=np.float64)
    if arr.size and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite; it holds {int(np.sum(~np.isfinite(arr)))} NaN")
    return arr


def _check_score_matrix(score_matrix, probe_ids, gallery_ids):
    s = check_array("score_matrix", score_matrix, ndim=2, dtype=np.float64)
    if not np.all(np.isfinite(s)):
        raise ValueError(
            f"score_matrix must be finite; it holds {int(np.sum(~np.isfinite(s)))} NaN or "
            "infinite values"
        )
    p = np.asarray(probe_ids)
    g = np.asarray(gallery_ids)
    if p.ndim != 1 or p.shape[0] != s.shape[0]:
        raise ValueError(
            f"probe_ids must have shape ({s.shape[0]},) (one per score_matrix row); got {p.shape}"
        )
    if g.ndim != 1 or g.shape[0] != s.shape[1]:
        raise ValueError(
            f"gallery_ids must have shape ({s.shape[1]},) (one per score_matrix column); "
            f"got {g.shape}"
        )
    if g.size == 0:
        raise ValueError("gallery_ids must not be empty")
    return s, p, g


def _subject_scores(s, g):
    """Collapse gallery columns to subjects: (n_probes, n_subjects) best scores."""
    subjects, inverse = np.unique(g, return_inverse=True)
    if subjects.size == g.size:
        order = np.argsort(inverse)
        return s[:, order], subjects
    out = np.full((s.shape[0], subjects.size), -np.inf)
    for j in range(subjects.size):
        out[:, j] = s[:, inverse == j].max(axis=1)
    return out, subjects


# ------------------------------------------------------------------ identification


def mated_ranks(score_matrix, probe_ids, gallery_ids):
    """Rank of each probe's own subject in its candidate list, and its score.

    Parameters
    ----------
    score_matrix : ndarray of shape (n_probes, n_gallery)
        Similarities of every probe to every gallery template.
    probe_ids, gallery_ids : array_like of shape (n_probes,) and (n_gallery,)
        Subject labels of rows and columns.

    Returns
    -------
    ranks : ndarray of shape (n_probes,), int
        1 for a mated probe whose subject scores highest. Ties count against the mated
        subject: ``rank = 1 + #(other subjects with score >= mated score)``. 0 for
        non-mated probes.
    mated_score : ndarray of shape (n_probes,)
        The mated subject's (best) score; NaN for non-mated probes.
    top_score : ndarray of shape (n_probes,)
        The best score over the whole gallery (what an open-set search thresholds).
    """
    s, p, g = _check_score_matrix(score_matrix, probe_ids, gallery_ids)
    subj_scores, subjects = _subject_scores(s, g)
    pos = np.searchsorted(subjects, p)
    pos_c = np.clip(pos, 0, subjects.size - 1)
    mated = subjects[pos_c] == p
    ranks = np.zeros(p.shape[0], dtype=np.int64)
    mscore = np.full(p.shape[0], np.nan)
    if mated.any():
        rows = np.flatnonzero(mated)
        ms = subj_scores[rows, pos_c[rows]]
        ge = subj_scores[rows] >= ms[:, None]
        ranks[rows] = ge.sum(axis=1)  # counts itself: 1 + others with score >= it
        mscore[rows] = ms
    top = subj_scores.max(axis=1)
    return ranks, mscore, top


def cmc(score_matrix, probe_ids, gallery_ids, max_rank=20):
    """Cumulative match characteristic of closed-set identification.

    Only mated probes count (non-mated probes have no correct answer in a closed set).

    Parameters
    ----------
    score_matrix : ndarray of shape (n_probes, n_gallery)
    probe_ids, gallery_ids : array_like of shape (n_probes,) and (n_gallery,)
    max_rank : int
        Highest rank reported; ranks beyond the number of gallery subjects repeat the
        last value (1.0).

    Returns
    -------
    rates : ndarray of shape (max_rank,)
        ``rates[k - 1]`` is the share of mated probes whose subject is within the top
        ``k`` candidates (ties pessimistic, see :func:`mated_ranks`).
    """
    if int(max_rank) < 1:
        raise ValueError(f"max_rank must be >= 1; got {max_rank}")
    ranks, _, _ = mated_ranks(score_matrix, probe_ids, gallery_ids)
    r = ranks[ranks > 0]
    if r.size == 0:
        raise ValueError("probe_ids holds no mated probe (no probe subject is in gallery_ids)")
    k = np.arange(1, int(max_rank) + 1)
    return (r[None, :] <= k[:, None]).mean(axis=1)


def _threshold_for_rate(nonmated, rate):
    """Smallest threshold with share of ``nonmated >= t`` at most ``rate``.

    With the non-mated scores sorted descending, ``k = floor(rate * n)`` of them may lie
    at or above the threshold; the threshold is the next float above the (k+1)-th
    largest. Ties straddling the cut are all excluded, so the achieved rate never
    exceeds ``rate``.
    """
    n = nonmated.size
    if n == 0:
        raise ValueError("need at least one non-mated score to set a threshold")
    k = int(np.floor(rate * n + 1e-9))
    if k >= n:
        return float(np.min(nonmated))
    desc = np.sort(nonmated)[::-1]
    return float(np.nextafter(desc[k], np.inf))


@dataclass(frozen=True)
class OperatingPoint:
    """A threshold and the error rates measured at it.

    Attributes
    ----------
    target : float
        The requested false-match (or false-positive identification) rate.
    threshold : float
        Scores ``>= threshold`` are matches.
    false_rate : float
        Achieved FMR (verification) or FPIR (identification), ``<= target``.
    miss_rate : float
        FNMR (verification) or FNIR (identification) at the threshold.
    n_nonmated, n_mated : int
        Number of non-mated and mated comparisons (or searches) behind the figures.
    resolved : bool
        False when ``target * n_nonmated < 1``: too few non-mated comparisons to measure
        that rate, the threshold is then just above the highest non-mated score.
    """

    target: float
    threshold: float
    false_rate: float
    miss_rate: float
    n_nonmated: int
    n_mated: int
    resolved: bool

    def to_dict(self) -> dict:
        return {
            "target": self.target,
            "threshold": self.threshold,
            "false_rate": self.false_rate,
            "miss_rate": self.miss_rate,
            "n_nonmated": self.n_nonmated,
            "n_mated": self.n_mated,
            "resolved": self.resolved,
        }


def _check_rate(name, rate):
    r = float(rate)
    if not 0.0 <= r <= 1.0:
        raise ValueError(f"{name} must be in [0, 1]; got {rate}")
    return r


def fnir_at_fpir(score_matrix, probe_ids, gallery_ids, fpir=(0.1, 0.01, 0.003), *, rank=1):
    """Open-set identification: FNIR at thresholds set for target FPIRs (NIST FRTE).

    The threshold for a target FPIR is set on the non-mated searches' top scores: the
    smallest threshold at which at most ``fpir`` of them return any candidate. A mated
    search misses (counts towards FNIR) when its subject is not among the first ``rank``
    candidates or scores below the threshold.

    Parameters
    ----------
    score_matrix : ndarray of shape (n_probes, n_gallery)
    probe_ids, gallery_ids : array_like of shape (n_probes,) and (n_gallery,)
    fpir : float or sequence of float
        Target false-positive identification rates.
    rank : int
        Candidate-list length considered for a hit (NIST reports rank 1).

    Returns
    -------
    dict of float to OperatingPoint
        Keyed by each target FPIR; ``false_rate`` is the achieved FPIR, ``miss_rate``
        the FNIR.
    """
    searches = _open_set_searches(score_matrix, probe_ids, gallery_ids)
    nonmated_top = searches[2][~searches[3]]
    targets = np.atleast_1d(np.asarray(fpir, dtype=np.float64))
    out = {}
    for t in targets:
        t = _check_rate("fpir", t)
        thr = _threshold_for_rate(nonmated_top, t)
        out[t] = _open_set_point(searches, thr, rank, t, bool(t * nonmated_top.size >= 1))
    return out


def _open_set_searches(score_matrix, probe_ids, gallery_ids):
    """``(ranks, mated_score, top_score, mated)`` of each search; both kinds required."""
    ranks, mscore, top = mated_ranks(score_matrix, probe_ids, gallery_ids)
    mated = ranks > 0
    if not mated.any():
        raise ValueError("probe_ids holds no mated probe (no probe subject is in gallery_ids)")
    if mated.all():
        raise ValueError(
            "probe_ids holds no non-mated probe; FPIR needs searches of subjects absent "
            "from the gallery"
        )
    return ranks, mscore, top, mated


def _open_set_point(searches, thr, rank, target, resolved) -> OperatingPoint:
    """FPIR (non-mated top score ``>= thr``) and FNIR (mate not in the first ``rank`` or
    below ``thr``) of the searches at ``thr``."""
    ranks, mscore, top, mated = searches
    hit = (ranks[mated] <= rank) & (mscore[mated] >= thr)
    return OperatingPoint(
        target=target,
        threshold=thr,
        false_rate=float(np.mean(top[~mated] >= thr)),
        miss_rate=float(1.0 - hit.mean()),
        n_nonmated=int((~mated).sum()),
        n_mated=int(mated.sum()),
        resolved=resolved,
    )


# -------------------------------------------------------------------- verification


def pair_scores(score_matrix, probe_ids, gallery_ids):
    """Split every probe–gallery comparison into mated and non-mated scores.

    Returns
    -------
    mated : ndarray of shape (n_mated_pairs,)
        Scores of pairs of the same subject.
    nonmated : ndarray of shape (n_nonmated_pairs,)
        Scores of pairs of different subjects.
    """
    s, p, g = _check_score_matrix(score_matrix, probe_ids, gallery_ids)
    same = p[:, None] == g[None, :]
    return s[same], s[~same]


def det(mated_scores, nonmated_scores):
    """Detection error trade-off: FMR and FNMR at every distinct threshold.

    Parameters
    ----------
    mated_scores : ndarray of shape (n_mated,)
    nonmated_scores : ndarray of shape (n_nonmated,)

    Returns
    -------
    fmr : ndarray of shape (n_thresholds,)
        Share of non-mated scores ``>= threshold``; decreasing.
    fnmr : ndarray of shape (n_thresholds,)
        Share of mated scores ``< threshold``; increasing.
    thresholds : ndarray of shape (n_thresholds,)
        The distinct scores in increasing order followed by ``+inf`` (where nothing
        matches: FMR 0, FNMR 1).
    """
    m = _check_scores("mated_scores", mated_scores)
    n = _check_scores("nonmated_scores", nonmated_scores)
    if m.size == 0 or n.size == 0:
        raise ValueError(
            f"need mated and non-mated scores; got {m.size} mated and {n.size} non-mated"
        )
    thresholds = np.concatenate([np.unique(np.concatenate([m, n])), [np.inf]])
    ms = np.sort(m)
    ns = np.sort(n)
    fnmr = np.searchsorted(ms, thresholds, side="left") / m.size
    fmr = 1.0 - np.searchsorted(ns, thresholds, side="left") / n.size
    return fmr, fnmr, thresholds


def roc(mated_scores, nonmated_scores):
    """Receiver operating characteristic: FMR and the true-match rate (1 - FNMR).

    Returns ``(fmr, tmr, thresholds)`` with thresholds in *decreasing* order (as
    :func:`sklearn.metrics.roc_curve` returns them, ``+inf`` first). See :func:`det`.
    """
    fmr, fnmr, thr = det(mated_scores, nonmated_scores)
    return fmr[::-1], 1.0 - fnmr[::-1], thr[::-1]


def eer(mated_scores, nonmated_scores):
    """Equal error rate: where FMR equals FNMR.

    With finite samples the DET is a staircase; the EER is taken on the segment between
    the last operating point with ``FNMR <= FMR`` and the next one, linearly
    interpolated (the rate a randomised choice between those two thresholds reaches).
    When an operating point has ``FMR == FNMR`` exactly, that value is returned.

    Returns
    -------
    float
    """
    fmr, fnmr, _ = det(mated_scores, nonmated_scores)
    diff = fmr - fnmr  # decreasing from >= 0 (t = min) to -1 (t = inf)
    exact = np.flatnonzero(diff == 0)
    if exact.size:
        return float(fmr[exact[0]])
    i = int(np.flatnonzero(diff > 0)[-1])
    j = i + 1
    lam = diff[i] / (diff[i] - diff[j])
    return float(fmr[i] + lam * (fmr[j] - fmr[i]))


def threshold_at_fmr(mated_scores, nonmated_scores, fmr):
    """Choose the verification threshold for a target false-match rate.

    The threshold is the smallest at which at most ``fmr`` of the non-mated scores match
    (so FNMR is as low as the target allows). This is what a gallery stores as its
    decision threshold.

    Parameters
    ----------
    mated_scores : ndarray of shape (n_mated,)
        Used for the FNMR reported at the threshold.
    nonmated_scores : ndarray of shape (n_nonmated,)
    fmr : float
        Target FMR in [0, 1].

    Returns
    -------
    OperatingPoint
        ``false_rate`` is the achieved FMR, ``miss_rate`` the FNMR.
    """
    m = _check_scores("mated_scores", mated_scores)
    n = _check_scores("nonmated_scores", nonmated_scores)
    t = _check_rate("fmr", fmr)
    if n.size == 0:
        raise ValueError("nonmated_scores must not be empty")
    thr = _threshold_for_rate(n, t)
    return OperatingPoint(
        target=t,
        threshold=thr,
        false_rate=float(np.mean(n >= thr)),
        miss_rate=float(np.mean(m < thr)) if m.size else float("nan"),
        n_nonmated=int(n.size),
        n_mated=int(m.size),
        resolved=bool(t * n.size >= 1),
    )


def identification_at_threshold(score_matrix, probe_ids, gallery_ids, threshold, *, rank=1):
    """Open-set identification at a given threshold: the FPIR and FNIR it gives.

    A non-mated search is a false positive when its top score is ``>= threshold``; a
    mated search misses when its subject is not among the first ``rank`` candidates or
    scores below the threshold (as :func:`fnir_at_fpir`).

    Returns
    -------
    OperatingPoint
        ``target`` is NaN (the threshold was given), ``false_rate`` the FPIR,
        ``miss_rate`` the FNIR.
    """
    thr = float(threshold)
    if not np.isfinite(thr):
        raise ValueError(f"threshold must be finite; got {threshold!r}")
    searches = _open_set_searches(score_matrix, probe_ids, gallery_ids)
    return _open_set_point(searches, thr, rank, float("nan"), True)


def fnmr_at_fmr(mated_scores, nonmated_scores, fmr=(1e-2, 1e-3)):
    """FNMR at the thresholds of target FMRs.

    Returns
    -------
    dict of float to OperatingPoint
        Keyed by each target FMR (see :func:`threshold_at_fmr`).
    """
    return {
        float(t): threshold_at_fmr(mated_scores, nonmated_scores, t)
        for t in np.atleast_1d(np.asarray(fmr, dtype=np.float64))
    }


def fta(acquired):
    """Failure-to-acquire rate (ISO/IEC 19795-1).

    Parameters
    ----------
    acquired : array_like of bool, shape (n_attempts,)
        True where the attempt produced a usable sample (here: a reconstruction and an
        aligned face), False where it was refused.

    Returns
    -------
    float
        The share of attempts that failed; NaN when there were no attempts.
    """
    a = np.asarray(acquired)
    if a.ndim != 1:
        raise ValueError(f"acquired must be a 1-D array of bool; got shape {a.shape}")
    if a.size == 0:
        return float("nan")
    if a.dtype != bool:
        if a.dtype.kind not in "iu" or not np.all((a == 0) | (a == 1)):
            raise ValueError(f"acquired must be boolean (or 0/1); got dtype {a.dtype}")
        a = a.astype(bool)
    return float(1.0 - a.mean())


# ----------------------------------------------------------------------- bootstrap


@dataclass(frozen=True)
class ConfidenceInterval:
    """A percentile-bootstrap interval: ``estimate`` on the data, ``low``–``high`` at ``level``.

    ``estimate``, ``low`` and ``high`` are floats for a scalar metric, arrays of the
    metric's shape otherwise.
    """

    estimate: object
    low: object
    high: object
    level: float
    n_boot: int


def bootstrap_ci(
    metric_fn, score_matrix, probe_ids, gallery_ids, *, n_boot=1000, level=0.95, seed=0
):
    """Confidence interval of a metric by bootstrap over probe subjects.

    Subjects, not probes, are resampled with replacement (their probes are correlated:
    the same face in several sessions); each drawn subject brings all its probe rows.
    Mated and non-mated probe subjects are resampled separately so that every replicate
    keeps both kinds in the original proportion. The gallery is kept fixed.

    Parameters
    ----------
    metric_fn : callable
        ``metric_fn(score_matrix, probe_ids, gallery_ids)`` returning a float or an
        array of fixed shape, for example ``lambda s, p, g: cmc(s, p, g, 5)`` or an EER
        through :func:`pair_scores`.
    score_matrix : ndarray of shape (n_probes, n_gallery)
    probe_ids, gallery_ids : array_like of shape (n_probes,) and (n_gallery,)
    n_boot : int
        Number of bootstrap replicates.
    level : float
        Coverage of the interval, in (0, 1).
    seed : int
        Seed of the resampling (the result is deterministic for a seed).

    Returns
    -------
    ConfidenceInterval
    """
    s, p, g = _check_score_matrix(score_matrix, probe_ids, gallery_ids)
    if not 0.0 < float(level) < 1.0:
        raise ValueError(f"level must be in (0, 1); got {level}")
    if int(n_boot) < 1:
        raise ValueError(f"n_boot must be >= 1; got {n_boot}")
    estimate = np.asarray(metric_fn(s, p, g), dtype=np.float64)
    subjects, inverse = np.unique(p, return_inverse=True)
    rows_of = [np.flatnonzero(inverse == k) for k in range(subjects.size)]
    in_gallery = np.isin(subjects, g)
    groups = [np.flatnonzero(in_gallery), np.flatnonzero(~in_gallery)]
    rng = np.random.default_rng(seed)
    reps = []
    for _ in range(int(n_boot)):
        drawn = [rng.choice(grp, size=grp.size, replace=True) for grp in groups if grp.size]
        picked = np.concatenate(drawn)
        rows = np.concatenate([rows_of[k] for k in picked])
        reps.append(np.asarray(metric_fn(s[rows], p[rows], g), dtype=np.float64))
    reps = np.stack(reps)
    alpha = (1.0 - float(level)) / 2.0
    low = np.quantile(reps, alpha, axis=0)
    high = np.quantile(reps, 1.0 - alpha, axis=0)
    if estimate.ndim == 0:
        estimate, low, high = float(estimate), float(low), float(high)
    return ConfidenceInterval(estimate, low, high, float(level), int(n_boot))


# ------------------------------------------------------------------------ summary


def evaluate_scores(
    score_matrix,
    probe_ids,
    gallery_ids,
    *,
    max_rank=20,
    fpir=(0.1, 0.01, 0.003),
    fmr=(1e-2, 1e-3),
    n_boot=0,
    level=0.95,
    seed=0,
):
    """Every identification and verification figure of one score matrix, as a dict.

    This is what ``facebooth eval identify`` reports per matcher. Verification pairs are
    all probe–gallery comparisons (mated: same subject). Non-mated probes enter FPIR and
    the non-mated verification pairs; mated probes enter the CMC.

    Parameters
    ----------
    score_matrix : ndarray of shape (n_probes, n_gallery)
    probe_ids, gallery_ids : array_like of shape (n_probes,) and (n_gallery,)
    max_rank : int
        Length of the CMC.
    fpir, fmr : sequence of float
        Target rates for open-set identification and verification.
    n_boot : int
        Bootstrap replicates for the confidence intervals (0: none).
    level, seed
        Interval coverage and resampling seed.

    Returns
    -------
    dict
        Keys ``n_probes``, ``n_mated_probes``, ``n_nonmated_probes``, ``n_gallery``,
        ``cmc`` (list), ``rank1``, ``rank5``, ``fnir_at_fpir`` ({str(fpir): FNIR}),
        ``fpir_operating_points``, ``eer``, ``fnmr_at_fmr`` ({str(fmr): FNMR}),
        ``fmr_operating_points`` and, with ``n_boot > 0``, ``ci`` with [low, high] of
        rank1, rank5, eer and every FNIR/FNMR.
    """
    s, p, g = _check_score_matrix(score_matrix, probe_ids, gallery_ids)
    ranks, _, _ = mated_ranks(s, p, g)
    n_mated = int((ranks > 0).sum())
    out = {
        "n_probes": int(p.size),
        "n_mated_probes": n_mated,
        "n_nonmated_probes": int(p.size - n_mated),
        "n_gallery": int(g.size),
        "n_gallery_subjects": int(np.unique(g).size),
    }
    curve = cmc(s, p, g, max_rank)
    out["cmc"] = curve.tolist()
    out["rank1"] = float(curve[0])
    out["rank5"] = float(curve[min(4, curve.size - 1)])
    if out["n_nonmated_probes"]:
        ops = fnir_at_fpir(s, p, g, fpir)
        out["fnir_at_fpir"] = {_key(k): v.miss_rate for k, v in ops.items()}
        out["fpir_operating_points"] = {_key(k): v.to_dict() for k, v in ops.items()}
    mated, nonmated = pair_scores(s, p, g)
    out["eer"] = eer(mated, nonmated)
    ops = fnmr_at_fmr(mated, nonmated, fmr)
    out["fnmr_at_fmr"] = {_key(k): v.miss_rate for k, v in ops.items()}
    out["fmr_operating_points"] = {_key(k): v.to_dict() for k, v in ops.items()}
    if n_boot:
        fpir_t = [float(x) for x in np.atleast_1d(fpir)] if out["n_nonmated_probes"] else []
        fmr_t = [float(x) for x in np.atleast_1d(fmr)]

        def _all(s_, p_, g_):
            c = cmc(s_, p_, g_, 5)
            m_, n_ = pair_scores(s_, p_, g_)
            vals = [c[0], c[-1], eer(m_, n_)]
            if fpir_t:
                vals += [v.miss_rate for v in fnir_at_fpir(s_, p_, g_, fpir_t).values()]
            vals += [v.miss_rate for v in fnmr_at_fmr(m_, n_, fmr_t).values()]
            return np.array(vals)

        ci = bootstrap_ci(_all, s, p, g, n_boot=n_boot, level=level, seed=seed)
        names = ["rank1", "rank5", "eer"]
        names += [f"fnir_at_fpir_{_key(t)}" for t in fpir_t]
        names += [f"fnmr_at_fmr_{_key(t)}" for t in fmr_t]
        out["ci"] = {
            "level": level,
            "n_boot": n_boot,
            "method": "percentile bootstrap over probe subjects",
            **{n: [float(lo), float(hi)] for n, lo, hi in zip(names, ci.low, ci.high, strict=True)},
        }
    return out


def _key(rate: float) -> str:
    """JSON key of a rate: 0.01 -> "0.01", 0.001 -> "0.001" (shortest round-trip repr)."""
    return repr(float(rate))


def check_disjoint_subjects(train_ids, test_ids, *, names=("training", "test")) -> None:
    """Refuse a training population that shares subjects with the test population.

    A learned descriptor or matcher evaluated on people it was trained on reports
    figures no new person would see.

    Parameters
    ----------
    train_ids, test_ids : array_like
        Subject labels of the training captures and of the test (gallery and probe)
        captures.
    names : tuple of str
        How the two populations are called in the message.

    Raises
    ------
    ValueError
        Naming up to five shared subjects and how many there are.
    """
    shared = np.intersect1d(np.asarray(train_ids), np.asarray(test_ids))
    if shared.size:
        shown = ", ".join(repr(_plain_id(s)) for s in shared[:5])
        more = f" and {shared.size - 5} more" if shared.size > 5 else ""
        raise ValueError(
            f"the {names[0]} subjects must be disjoint from the {names[1]} subjects; "
            f"{shared.size} appear in both: {shown}{more}"
        )


def _plain_id(v):
    return v.item() if isinstance(v, np.generic) else v
