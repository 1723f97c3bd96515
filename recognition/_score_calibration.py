"""Scores to estimated false-match rates, and thresholds with the support behind them.

A decision threshold is only as good as the non-mated comparisons it rests on: with
``n`` of them, an FMR below about ``3 / n`` cannot be told from zero (no false match
seen in ``n`` trials bounds the rate at ``3 / n`` with 95 % confidence, the "rule of
three"). :class:`ImpostorTailCalibration` maps a score to the estimated FMR of a
threshold at that score: the empirical survival function of the non-mated scores where
it has data, and a generalised Pareto fit of the upper tail (peaks over threshold, the
extreme-value model of a distribution's tail) where single comparisons become rare.
:func:`bootstrap_threshold` gives the threshold for a target FMR with a percentile
bootstrap interval over people, since comparisons of the same person are not independent.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from recognition._estimator import Estimator, check_fitted
from recognition._metrics import ConfidenceInterval

__all__ = [
    "ImpostorTailCalibration",
    "ThresholdSupport",
    "bootstrap_threshold",
    "nonmated_pairs",
    "smallest_supported_fmr",
]

RULE_OF_THREE = 3.0  # no false match in n trials bounds the rate below 3/n at 95 %


def smallest_supported_fmr(n_nonmated: int) -> float:
    """The smallest FMR that ``n_nonmated`` comparisons support (``3 / n``, the rule of three)."""
    n = int(n_nonmated)
    return float("inf") if n <= 0 else RULE_OF_THREE / n


def _pareto_pwm(exceedances: np.ndarray) -> tuple[float, float]:
    """Shape and scale of a generalised Pareto fit by probability-weighted moments.

    Hosking & Wallis (1987): with ``a0`` the mean of the exceedances and ``a1`` their
    mean weighted by ``1 - p_i`` (plotting positions ``p_i = (i - 0.35) / n``),
    ``k = a0 / (a0 - 2 a1) - 2`` and ``sigma = 2 a0 a1 / (a0 - 2 a1)``; SciPy's shape is
    ``-k``. Closed form: the starting point of the maximum-likelihood fit.
    """
    y = np.sort(exceedances)
    n = y.size
    p = (np.arange(1, n + 1) - 0.35) / n
    a0 = float(y.mean())
    a1 = float(np.mean((1.0 - p) * y))
    denom = a0 - 2.0 * a1
    if not denom > 0:
        raise ValueError("the non-mated scores' tail cannot be fitted (degenerate exceedances)")
    k = a0 / denom - 2.0
    return -k, 2.0 * a0 * a1 / denom


def _check_scores(name, scores) -> np.ndarray:
    s = np.asarray(scores, dtype=np.float64).ravel()
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{name} must be finite; got {int(np.sum(~np.isfinite(s)))} non-finite")
    return s


def _check_fmr(fmr) -> float:
    f = float(fmr)
    if not 0.0 < f < 1.0:
        raise ValueError(f"fmr must be in (0, 1); got {fmr!r}")
    return f


def _pareto_sf(x, shape: float, scale: float):
    """Survival function of the generalised Pareto distribution (SciPy's parametrisation).

    Written out so that a booth's identify need not import ``scipy.stats`` (a second).
    """
    z = np.maximum(np.asarray(x, dtype=np.float64), 0.0) / scale
    if abs(shape) < 1e-12:
        return np.exp(-z)
    base = 1.0 + shape * z
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(base > 0, np.power(np.maximum(base, 1e-300), -1.0 / shape), 0.0)
    return out


def _pareto_isf(q: float, shape: float, scale: float) -> float:
    """Inverse of :func:`_pareto_sf` for ``q`` in (0, 1]."""
    if abs(shape) < 1e-12:
        return float(-scale * np.log(q))
    return float(scale / shape * (q ** (-shape) - 1.0))


class ImpostorTailCalibration(Estimator):
    """Estimated FMR of a score from the non-mated score distribution (higher: more alike).

    ``fmr(s)`` estimates P(non-mated score >= s). Below the tail's start ``u`` (the
    ``1 - tail_fraction`` quantile) it interpolates the empirical survival function on a
    table of quantiles; above ``u`` it is ``p_u * (1 - G(s - u))`` with ``G`` a
    generalised Pareto distribution fitted by maximum likelihood to the exceedances. The
    fit is what lets a rate between ``1 / n`` and ``3 / n`` be estimated smoothly; rates
    below ``3 / n`` are refused by :meth:`threshold_at` (the data cannot support them).

    Parameters
    ----------
    tail_fraction : float
        Share of the highest non-mated scores the Pareto tail is fitted to.
    min_tail : int
        The tail holds at least this many scores (else the fraction is raised).
    n_quantiles : int
        Size of the table that stores the body of the distribution.

    Attributes
    ----------
    n_nonmated_ : int
    tail_start_ : float
        ``u``, where the tail begins.
    tail_rate_ : float
        ``p_u``, the share of non-mated scores above ``u``.
    shape_, scale_ : float
        Shape (xi) and scale (beta) of the fitted generalised Pareto distribution.
    quantile_scores_, quantile_survival_ : ndarray of shape (n_quantiles,)
        The body: scores increasing, their empirical survival decreasing.
    """

    def __init__(self, tail_fraction: float = 0.01, min_tail: int = 100, n_quantiles: int = 256):
        self.tail_fraction = tail_fraction
        self.min_tail = min_tail
        self.n_quantiles = n_quantiles

    def fit(self, nonmated_scores, y=None):
        """Fit to non-mated scores of shape (n,); ``y`` is ignored."""
        from scipy import stats

        if not 0.0 < float(self.tail_fraction) < 0.5:
            raise ValueError(f"tail_fraction must be in (0, 0.5); got {self.tail_fraction!r}")
        if int(self.min_tail) < 10:
            raise ValueError(f"min_tail must be at least 10; got {self.min_tail!r}")
        if int(self.n_quantiles) < 8:
            raise ValueError(f"n_quantiles must be at least 8; got {self.n_quantiles!r}")
        s = np.sort(_check_scores("nonmated_scores", nonmated_scores))
        n = s.size
        if n < 2 * int(self.min_tail):
            raise ValueError(
                f"nonmated_scores must hold at least {2 * int(self.min_tail)} scores to fit a "
                f"tail of {int(self.min_tail)}; got {n}"
            )
        n_tail = max(int(self.min_tail), int(round(float(self.tail_fraction) * n)))
        u = float(s[n - n_tail - 1])
        exceed = s[n - n_tail :] - u
        exceed = exceed[exceed > 0]
        if exceed.size < 10:
            raise ValueError(
                f"the non-mated scores' upper tail has {exceed.size} distinct values above "
                f"{u:.6g}; too few to fit (are the scores quantised?)"
            )
        # maximum likelihood, started from the closed-form moments fit
        shape0, scale0 = _pareto_pwm(exceed)
        shape, _loc, scale = stats.genpareto.fit(exceed, shape0, floc=0.0, scale=scale0)
        self.n_nonmated_ = int(n)
        self.tail_start_ = u
        self.tail_rate_ = float(exceed.size / n)
        self.shape_ = float(shape)
        self.scale_ = float(scale)
        # The body: survival P(S >= s) at n_quantiles scores from the minimum to u.
        ranks = np.unique(np.linspace(0, n - n_tail - 1, int(self.n_quantiles)).round().astype(int))
        self.quantile_scores_ = s[ranks]
        self.quantile_survival_ = 1.0 - ranks / n
        return self

    def _fitted(self):
        check_fitted(self, "shape_")

    def fmr(self, scores) -> np.ndarray:
        """Estimated FMR of a threshold at each score, shape of ``scores``."""
        self._fitted()
        s = np.asarray(scores, dtype=np.float64)
        body = np.interp(
            s, self.quantile_scores_, self.quantile_survival_, left=1.0, right=self.tail_rate_
        )
        excess = np.maximum(s - self.tail_start_, 0.0)
        tail = self.tail_rate_ * _pareto_sf(excess, self.shape_, self.scale_)
        return np.where(s > self.tail_start_, tail, body)

    @property
    def smallest_supported_fmr_(self) -> float:
        """``3 / n_nonmated_``: lower target FMRs are refused."""
        self._fitted()
        return smallest_supported_fmr(self.n_nonmated_)

    def threshold_at(self, fmr: float) -> float:
        """The score whose estimated FMR is ``fmr``; ValueError below what the data support."""
        self._fitted()
        f = _check_fmr(fmr)
        floor = self.smallest_supported_fmr_
        if f < floor:
            raise ValueError(
                f"target FMR {f:g} is below what {self.n_nonmated_} non-mated comparisons "
                f"support (at least {floor:.2g} = 3/{self.n_nonmated_}): a larger population "
                f"or a higher target FMR is needed"
            )
        if f >= self.tail_rate_:
            # survival decreases along the table: interpolate score against log survival
            return float(
                np.interp(-np.log(f), -np.log(self.quantile_survival_), self.quantile_scores_)
            )
        return self.tail_start_ + _pareto_isf(f / self.tail_rate_, self.shape_, self.scale_)

    def get_state(self) -> dict:
        """JSON-able state (see :meth:`from_state`)."""
        self._fitted()
        return {
            "params": self.get_params(),
            "n_nonmated": self.n_nonmated_,
            "tail_start": self.tail_start_,
            "tail_rate": self.tail_rate_,
            "shape": self.shape_,
            "scale": self.scale_,
            "quantile_scores": [float(v) for v in self.quantile_scores_],
            "quantile_survival": [float(v) for v in self.quantile_survival_],
        }

    @classmethod
    def from_state(cls, state: dict) -> ImpostorTailCalibration:
        """The calibration that :meth:`get_state` described."""
        try:
            obj = cls(**state.get("params", {}))
            obj.n_nonmated_ = int(state["n_nonmated"])
            obj.tail_start_ = float(state["tail_start"])
            obj.tail_rate_ = float(state["tail_rate"])
            obj.shape_ = float(state["shape"])
            obj.scale_ = float(state["scale"])
            obj.quantile_scores_ = np.asarray(state["quantile_scores"], dtype=np.float64)
            obj.quantile_survival_ = np.asarray(state["quantile_survival"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"score calibration state is damaged: {exc}") from None
        q = obj.quantile_scores_
        if q.ndim != 1 or q.shape != obj.quantile_survival_.shape or np.any(np.diff(q) < 0):
            raise ValueError(
                "score calibration state is damaged: its quantile table is not monotone"
            )
        return obj


def nonmated_pairs(score_matrix, labels) -> tuple[np.ndarray, np.ndarray]:
    """Mated and non-mated scores of a symmetric all-against-all score matrix.

    Each unordered pair of captures counts once (upper triangle, diagonal excluded).

    Parameters
    ----------
    score_matrix : ndarray of shape (n, n)
    labels : array_like of shape (n,)

    Returns
    -------
    mated, nonmated : ndarray
    """
    s = np.asarray(score_matrix, dtype=np.float64)
    y = np.asarray(labels)
    if s.ndim != 2 or s.shape[0] != s.shape[1] or s.shape[0] != y.shape[0]:
        raise ValueError(
            f"score_matrix must be square with one row per label; got {s.shape} for {y.shape[0]} labels"
        )
    iu = np.triu_indices(y.shape[0], k=1)
    same = y[iu[0]] == y[iu[1]]
    values = s[iu]
    return values[same], values[~same]


@dataclass(frozen=True)
class ThresholdSupport:
    """A threshold for a target FMR and what it rests on.

    Attributes
    ----------
    threshold : float
    target_fmr : float
    interval : ConfidenceInterval
        Percentile bootstrap interval of the threshold over people.
    n_people, n_mated, n_nonmated : int
    smallest_supported_fmr : float
        ``3 / n_nonmated``.
    fnmr : float
        Share of the mated comparisons below the threshold.
    calibration : ImpostorTailCalibration
        Fitted on all the non-mated scores.
    """

    threshold: float
    target_fmr: float
    interval: ConfidenceInterval
    n_people: int
    n_mated: int
    n_nonmated: int
    smallest_supported_fmr: float
    fnmr: float
    calibration: ImpostorTailCalibration

    def to_dict(self) -> dict:
        """JSON-able, with the calibration's state."""
        return {
            "threshold": self.threshold,
            "target_fmr": self.target_fmr,
            "interval": [float(self.interval.low), float(self.interval.high)],
            "level": self.interval.level,
            "n_boot": self.interval.n_boot,
            "n_people": self.n_people,
            "n_mated": self.n_mated,
            "n_nonmated": self.n_nonmated,
            "smallest_supported_fmr": self.smallest_supported_fmr,
            "fnmr": self.fnmr,
            "calibration": self.calibration.get_state(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> ThresholdSupport:
        """The support that :meth:`to_dict` described."""
        try:
            low, high = (float(v) for v in d["interval"])
            interval = ConfidenceInterval(
                float(d["threshold"]), low, high, float(d["level"]), int(d["n_boot"])
            )
            return cls(
                threshold=float(d["threshold"]),
                target_fmr=float(d["target_fmr"]),
                interval=interval,
                n_people=int(d["n_people"]),
                n_mated=int(d["n_mated"]),
                n_nonmated=int(d["n_nonmated"]),
                smallest_supported_fmr=float(d["smallest_supported_fmr"]),
                fnmr=float(d["fnmr"]),
                calibration=ImpostorTailCalibration.from_state(d["calibration"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"threshold support is damaged: {exc}") from None


def bootstrap_threshold(
    score_matrix,
    labels,
    target_fmr: float,
    *,
    n_boot: int = 200,
    level: float = 0.95,
    seed: int = 0,
    calibration: ImpostorTailCalibration | None = None,
) -> ThresholdSupport:
    """The threshold for ``target_fmr`` on an all-against-all comparison, with its interval.

    The threshold is the calibration's (:meth:`ImpostorTailCalibration.threshold_at`)
    fitted on every non-mated pair; the interval resamples people with replacement (each
    drawn person brings all their captures; copies of one person are not compared with
    each other) and refits.

    Parameters
    ----------
    score_matrix : ndarray of shape (n, n)
        Symmetric scores of n captures against each other (higher: more alike).
    labels : array_like of shape (n,)
        The person of each capture.
    target_fmr : float
    n_boot : int
        Bootstrap replicates (at least 1).

    Raises
    ------
    ValueError
        When ``target_fmr`` is below ``3 / n_nonmated``.
    """
    f = _check_fmr(target_fmr)
    if int(n_boot) < 1:
        raise ValueError(f"n_boot must be at least 1; got {n_boot!r}")
    if not 0.0 < float(level) < 1.0:
        raise ValueError(f"level must be in (0, 1); got {level!r}")
    s = np.asarray(score_matrix, dtype=np.float64)
    y = np.asarray(labels)
    mated, nonmated = nonmated_pairs(s, y)
    floor = smallest_supported_fmr(nonmated.size)
    if f < floor:
        raise ValueError(
            f"target FMR {f:g} is below what {nonmated.size} non-mated comparisons support "
            f"(at least {floor:.2g} = 3/{nonmated.size}): a larger population or a higher "
            f"target FMR is needed"
        )
    base = calibration if calibration is not None else ImpostorTailCalibration()
    cal = ImpostorTailCalibration(**base.get_params()).fit(nonmated)
    threshold = cal.threshold_at(f)
    people, inverse = np.unique(y, return_inverse=True)
    rows_of = [np.flatnonzero(inverse == k) for k in range(people.size)]
    rng = np.random.default_rng(seed)
    reps = np.empty(int(n_boot))
    for b in range(int(n_boot)):
        drawn = rng.integers(people.size, size=people.size)
        rows = np.concatenate([rows_of[k] for k in drawn])
        # the copy index keeps copies of one person apart from each other
        copy = np.repeat(np.arange(people.size), [rows_of[k].size for k in drawn])
        sub = s[np.ix_(rows, rows)]
        iu = np.triu_indices(rows.size, k=1)
        differ = inverse[rows][iu[0]] != inverse[rows][iu[1]]
        nm = sub[iu][differ & (copy[iu[0]] != copy[iu[1]])]
        rep = ImpostorTailCalibration(**base.get_params()).fit(nm)
        reps[b] = rep.threshold_at(max(f, rep.smallest_supported_fmr_))
    alpha = (1.0 - float(level)) / 2.0
    interval = ConfidenceInterval(
        threshold,
        float(np.quantile(reps, alpha)),
        float(np.quantile(reps, 1.0 - alpha)),
        float(level),
        int(n_boot),
    )
    return ThresholdSupport(
        threshold=float(threshold),
        target_fmr=f,
        interval=interval,
        n_people=int(people.size),
        n_mated=int(mated.size),
        n_nonmated=int(nonmated.size),
        smallest_supported_fmr=floor,
        fnmr=float(np.mean(mated < threshold)) if mated.size else float("nan"),
        calibration=cal,
    )
