"""Matchers: similarity of descriptor vectors, 1:N identification and 1:1 verification.

Every matcher is a scikit-learn-style estimator: ``__init__`` stores parameters,
``fit(train_X, train_y)`` learns what the metric needs and returns ``self``, and
``score(probe_X, gallery_X)`` returns a similarity matrix (higher means more alike).
``identify`` and ``verify`` are built on ``score``. Thresholds for decisions come from
:func:`recognition.threshold_at_fmr` on a labelled gallery.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from _checks import check_array, check_option
from recognition._estimator import Estimator, check_fitted

DEFAULT_GROUP_WEIGHTS = {"normals": 0.7, "albedo": 0.3}


@dataclass(frozen=True)
class Candidate:
    """One entry of a candidate list: a gallery subject, its score and rank (1 = best)."""

    subject: object
    score: float
    rank: int


@dataclass(frozen=True)
class Identification:
    """The result of one 1:N search.

    Attributes
    ----------
    candidates : tuple of Candidate
        The ``top_k`` best gallery subjects, best first (a subject's score is its best
        template's).
    threshold : float or None
        The decision threshold used, if any.
    known : bool or None
        Whether the best candidate reaches ``threshold`` (None without a threshold).
    """

    candidates: tuple
    threshold: float | None = None
    known: bool | None = None

    @property
    def subject(self):
        """The identified subject when ``known``, else None."""
        return self.candidates[0].subject if self.known else None


def _check_X(name, X, n_features=None) -> np.ndarray:
    arr = check_array(name, X, ndim=(1, 2), finite=True, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if n_features is not None and arr.shape[1] != n_features:
        raise ValueError(f"{name} must have {n_features} features per row; got {arr.shape[1]}")
    return arr


class _Matcher(Estimator):
    """Shared identify/verify logic; subclasses implement ``fit`` and ``_score``."""

    def score(self, probe_X, gallery_X):
        """Similarity of every probe to every gallery vector.

        Parameters
        ----------
        probe_X : ndarray of shape (n_probes, n_features)
        gallery_X : ndarray of shape (n_gallery, n_features)

        Returns
        -------
        ndarray of shape (n_probes, n_gallery)
            Higher means more alike.
        """
        check_fitted(self)
        p = _check_X("probe_X", probe_X, self.n_features_in_)
        g = _check_X("gallery_X", gallery_X, self.n_features_in_)
        return self._score(p, g)

    def identify(self, probe_X, gallery_X, gallery_ids, top_k=5, *, threshold=None):
        """1:N search: ranked candidate subjects for every probe.

        Parameters
        ----------
        probe_X : ndarray of shape (n_probes, n_features) or (n_features,)
        gallery_X : ndarray of shape (n_gallery, n_features)
        gallery_ids : array_like of shape (n_gallery,)
            Subject of each gallery row; a subject may have several rows.
        top_k : int
            Length of each candidate list (at most the number of gallery subjects).
        threshold : float, optional
            Decision threshold: ``known`` is set when the best score reaches it.

        Returns
        -------
        list of Identification
            One per probe. Ties are broken by gallery order (stable sort).
        """
        ids = np.asarray(gallery_ids)
        g = _check_X("gallery_X", gallery_X)
        if ids.shape != (g.shape[0],):
            raise ValueError(
                f"gallery_ids must have shape ({g.shape[0]},) (one per gallery_X row); "
                f"got {ids.shape}"
            )
        if int(top_k) < 1:
            raise ValueError(f"top_k must be >= 1; got {top_k}")
        s = self.score(probe_X, g)
        # subjects in order of first appearance, so ties are broken by gallery order
        uniq, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
        order = np.argsort(first)
        subjects = uniq[order]
        position = np.empty(uniq.size, dtype=np.int64)
        position[order] = np.arange(uniq.size)
        col_subject = position[inverse.ravel()]
        subj_scores = np.empty((s.shape[0], subjects.size))
        for j in range(subjects.size):
            subj_scores[:, j] = s[:, col_subject == j].max(axis=1)
        k = min(int(top_k), subjects.size)
        results = []
        for row in subj_scores:
            best = np.argsort(-row, kind="stable")[:k]
            cands = tuple(
                Candidate(subject=_plain(subjects[b]), score=float(row[b]), rank=r + 1)
                for r, b in enumerate(best)
            )
            known = None if threshold is None else bool(cands[0].score >= threshold)
            results.append(
                Identification(
                    candidates=cands,
                    threshold=None if threshold is None else float(threshold),
                    known=known,
                )
            )
        return results

    def verify(self, probe_X, claimed_X, threshold):
        """1:1 verification of probes against the templates of a claimed subject.

        Parameters
        ----------
        probe_X : ndarray of shape (n_probes, n_features) or (n_features,)
        claimed_X : ndarray of shape (n_templates, n_features) or (n_features,)
            The claimed subject's enrolled templates; a probe's score is its best one.
        threshold : float
            Scores ``>= threshold`` are accepted.

        Returns
        -------
        scores : ndarray of shape (n_probes,)
        accepted : ndarray of shape (n_probes,), bool
        """
        thr = float(threshold)
        if not np.isfinite(thr):
            raise ValueError(f"threshold must be finite; got {threshold}")
        s = self.score(probe_X, claimed_X).max(axis=1)
        return s, s >= thr

    # -------------------------------------------------------------- persistence
    def get_state(self) -> dict:
        """The fitted matcher as ``{"kind", "params", "arrays"}`` (JSON-able + ndarrays)."""
        check_fitted(self)
        params = {k: _jsonable(v) for k, v in self.get_params().items()}
        arrays = {k: np.asarray(getattr(self, k)) for k in self._state_arrays}
        return {"kind": type(self).__name__, "params": params, "arrays": arrays}

    @classmethod
    def from_state(cls, state: dict):
        """Rebuild a fitted matcher from :meth:`get_state`'s dict."""
        if state.get("kind") != cls.__name__:
            raise ValueError(f"state must be of a {cls.__name__}; got {state.get('kind')!r}")
        obj = cls(**state["params"])
        for k in cls._state_arrays:
            if k not in state["arrays"]:
                raise ValueError(f"state of {cls.__name__} lacks array {k!r}")
            val = np.asarray(state["arrays"][k])
            setattr(obj, k, val.item() if val.ndim == 0 and k == "n_features_in_" else val)
        obj.n_features_in_ = int(obj.n_features_in_)
        obj._post_load()
        return obj

    def _post_load(self):
        pass


def _plain(value):
    return value.item() if isinstance(value, np.generic) else value


def _jsonable(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return _plain(v)


class EuclideanMatcher(_Matcher):
    """Similarity ``-||p - g||``: the negated Euclidean distance of descriptor vectors.

    ``fit`` only records the number of features (the distance needs nothing learned).
    """

    _state_arrays = ("n_features_in_",)

    def fit(self, train_X, train_y=None):
        X = _check_X("train_X", train_X)
        self.n_features_in_ = int(X.shape[1])
        return self

    def _score(self, p, g):
        d2 = (p * p).sum(1)[:, None] + (g * g).sum(1)[None, :] - 2.0 * p @ g.T
        return -np.sqrt(np.maximum(d2, 0.0))


class CosineMatcher(_Matcher):
    """Cosine similarity of descriptor vectors, centred on the training mean.

    Parameters
    ----------
    center : bool
        Subtract the mean of ``train_X`` before the cosine (the angle between raw
        coefficient vectors depends on where the origin lies).
    """

    _state_arrays = ("n_features_in_", "mean_")

    def __init__(self, center=True):
        self.center = center

    def fit(self, train_X, train_y=None):
        X = _check_X("train_X", train_X)
        self.n_features_in_ = int(X.shape[1])
        self.mean_ = X.mean(axis=0) if self.center else np.zeros(X.shape[1])
        return self

    def _score(self, p, g):
        return _unit(p - self.mean_) @ _unit(g - self.mean_).T


def _unit(X):
    n = np.linalg.norm(X, axis=1, keepdims=True)
    return X / np.where(n > 0, n, 1.0)


class WithinScatterMatcher(_Matcher):
    """The within-person-scatter metric of Fransens, Strecha and Van Gool (2005, eq. 19).

    For each feature group ``k`` (normals, albedo) the coefficients are centred and
    whitened by the model covariance ``Sigma_k`` (learned from ``train_X``); in that
    space the pooled within-person scatter ``C_k`` of people captured several times is
    estimated, and two vectors are compared by the normalised inner product

        d_k(p, g) = <p, C_k^-1 g> / sqrt(<p, C_k^-1 p> <g, C_k^-1 g>)

    (directions along which a person's captures vary count little). The score is
    ``sum_k w_k d_k`` with group weights ``w`` (default normals 0.7, albedo 0.3), in
    [-1, 1].

    Parameters
    ----------
    groups : array_like of str, shape (n_features,), optional
        Feature group of every column (e.g. ``descriptor.feature_groups_``); None puts
        all columns in one group.
    weights : dict of str to float, optional
        Weight of each group; default ``{"normals": 0.7, "albedo": 0.3}``. Weights of
        the groups present are renormalised to sum to 1.
    shrinkage : float
        Shrinkage of the within-person scatter towards a multiple of the identity, in
        [0, 1); makes it invertible when there are few repeated captures.

    Attributes
    ----------
    transforms_ : ndarray of shape (n_features, n_features)
        Block-diagonal map ``C_k^-1/2 Sigma_k^-1/2`` applied after centring.
    mean_ : ndarray of shape (n_features,)
    group_weights_ : ndarray of shape (n_groups,)
    group_index_ : ndarray of shape (n_features,), int
        Group number of each column.
    """

    _state_arrays = ("n_features_in_", "mean_", "transforms_", "group_weights_", "group_index_")

    def __init__(self, groups=None, weights=None, shrinkage=0.05):
        self.groups = groups
        self.weights = weights
        self.shrinkage = shrinkage

    def fit(self, train_X, train_y):
        """Learn the model whitening and the pooled within-person scatter.

        Parameters
        ----------
        train_X : ndarray of shape (n_samples, n_features)
            Descriptors of a training population (not the test subjects).
        train_y : array_like of shape (n_samples,)
            Person labels; some people must have at least two samples.
        """
        X = _check_X("train_X", train_X)
        y = np.asarray(train_y)
        if y.shape != (X.shape[0],):
            raise ValueError(
                f"train_y must have shape ({X.shape[0]},) (one label per train_X row); "
                f"got {y.shape}"
            )
        if not 0.0 <= float(self.shrinkage) < 1.0:
            raise ValueError(f"shrinkage must be in [0, 1); got {self.shrinkage}")
        n, d = X.shape
        labels = ["all"] * d if self.groups is None else [str(g) for g in self.groups]
        if len(labels) != d:
            raise ValueError(f"groups must have one label per feature ({d}); got {len(labels)}")
        names = list(dict.fromkeys(labels))
        weights = DEFAULT_GROUP_WEIGHTS if self.weights is None else dict(self.weights)
        if self.groups is None:
            w = np.array([1.0])
        else:
            missing = [g for g in names if g not in weights]
            if missing:
                raise ValueError(
                    f"weights must give a weight for every group; missing {missing} "
                    f"(got {sorted(weights)})"
                )
            w = np.array([float(weights[g]) for g in names])
            if np.any(w < 0) or w.sum() <= 0:
                raise ValueError(f"weights must be non-negative with a positive sum; got {weights}")
            w = w / w.sum()
        _, inv, counts = np.unique(y, return_inverse=True, return_counts=True)
        if np.sum(counts >= 2) == 0:
            raise ValueError(
                "train_y must hold people with at least two samples each (the within-person "
                "scatter needs repeated captures)"
            )
        dof = n - counts.size
        self.n_features_in_ = int(d)
        self.mean_ = X.mean(axis=0)
        gidx = np.array([names.index(g) for g in labels], dtype=np.int64)
        T = np.zeros((d, d))
        for k in range(len(names)):
            cols = np.flatnonzero(gidx == k)
            Xk = X[:, cols] - self.mean_[cols]
            W1 = _inv_sqrt(np.cov(Xk, rowvar=False, bias=False).reshape(cols.size, cols.size))
            Z = Xk @ W1
            centroids = np.zeros((counts.size, cols.size))
            np.add.at(centroids, inv, Z)
            centroids /= counts[:, None]
            R = Z - centroids[inv]
            Cw = R.T @ R / max(dof, 1)
            a = float(self.shrinkage)
            Cw = (1 - a) * Cw + a * (np.trace(Cw) / cols.size) * np.eye(cols.size)
            T[np.ix_(cols, cols)] = W1 @ _inv_sqrt(Cw)
        self.transforms_ = T
        self.group_weights_ = w
        self.group_index_ = gidx
        return self

    def _score(self, p, g):
        P = (p - self.mean_) @ self.transforms_
        G = (g - self.mean_) @ self.transforms_
        out = np.zeros((p.shape[0], g.shape[0]))
        for k, wk in enumerate(self.group_weights_):
            cols = self.group_index_ == k
            out += wk * (_unit(P[:, cols]) @ _unit(G[:, cols]).T)
        return out


def _inv_sqrt(C, rel_floor=1e-10):
    """Symmetric inverse square root with eigenvalues floored relative to the largest."""
    vals, vecs = np.linalg.eigh((C + C.T) / 2)
    floor = max(float(vals.max()), 1e-300) * rel_floor
    vals = np.maximum(vals, floor)
    return (vecs / np.sqrt(vals)) @ vecs.T


MATCHER_NAMES = ("euclidean", "cosine", "within_scatter")


def make_matcher(name, *, groups=None, weights=None):
    """An unfitted matcher by name: ``"euclidean"``, ``"cosine"`` or ``"within_scatter"``.

    ``groups`` and ``weights`` are passed to :class:`WithinScatterMatcher` (ignored by
    the others).
    """
    check_option("matcher", name, MATCHER_NAMES)
    if name == "euclidean":
        return EuclideanMatcher()
    if name == "cosine":
        return CosineMatcher()
    return WithinScatterMatcher(groups=groups, weights=weights)


def fit_matchers(train_X, train_y, *, names=MATCHER_NAMES, groups=None, weights=None) -> dict:
    """Fit several matchers on the same training descriptors (for side-by-side evaluation).

    Parameters
    ----------
    train_X : ndarray of shape (n_samples, n_features)
        Descriptors of the training population.
    train_y : array_like of shape (n_samples,)
        Person labels.
    names : sequence of str
        Matchers to fit (see :func:`make_matcher`).
    groups, weights
        Feature groups (e.g. ``descriptor.feature_groups_``) and group weights of the
        within-scatter matcher.

    Returns
    -------
    dict of str to fitted matcher
    """
    return {n: make_matcher(n, groups=groups, weights=weights).fit(train_X, train_y) for n in names}
