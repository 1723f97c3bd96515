"""1:N search indexes over template vectors: exact (brute force) and approximate (HNSW).

Both indexes share one interface: ``fit(X, ids)`` (replace the contents), ``add(X, ids)``,
``remove(ids)`` and ``search(Q, k) -> (ids, scores)``. They hold vectors already mapped
into a *search space* where the matcher's score is a plain inner product (``"ip"``) or a
negated Euclidean distance (``"l2"``); :func:`search_space` gives that map for each of
the booth's matchers:

- :class:`~recognition.EuclideanMatcher`: the identity map, metric ``"l2"``; the score
  ``-||q - g||`` is returned as it is.
- :class:`~recognition.CosineMatcher`: ``x -> (x - mean_) / ||x - mean_||``, metric ``"ip"``:
  the inner product of unit vectors is their cosine.
- :class:`~recognition.WithinScatterMatcher`: ``x -> (x - mean_) @ transforms_``, then each
  feature group's columns scaled to unit length and by ``sqrt(w_k)``, metric ``"ip"``:
  ``<q', g'> = sum_k w_k <q_k, g_k> / (||q_k|| ||g_k||)``, the matcher's eq. 19 score.

So an index's scores are the matcher's scores, and its ranking the matcher's ranking.
Removal takes a vector out of memory (its row is overwritten), not only out of the
results: erasing a subject must erase its templates.
"""

from __future__ import annotations

import numpy as np

from _checks import check_array, check_option

METRICS = ("ip", "l2")


class SearchSpace:
    """A matcher's score as an inner product (or a Euclidean distance) after a fixed map.

    Parameters
    ----------
    metric : {"ip", "l2"}
        ``"ip"``: the score is ``<transform(q), transform(g)>``; ``"l2"``: it is
        ``-||transform(q) - transform(g)||``.
    offset : ndarray of shape (n_features,)
        Subtracted before ``matrix``.
    matrix : ndarray of shape (n_features, n_out) or None
        Linear map applied after the offset (None: the identity).
    groups : ndarray of shape (n_out,), int, or None
        Output columns normalised to unit length together (None: no normalisation).
    group_scales : ndarray of shape (n_groups,)
        Factor of each group after normalisation.
    """

    def __init__(self, metric, offset, matrix=None, groups=None, group_scales=None):
        self.metric = check_option("metric", metric, METRICS)
        self.offset = np.asarray(offset, dtype=np.float64)
        self.matrix = None if matrix is None else np.asarray(matrix, dtype=np.float64)
        self.groups = None if groups is None else np.asarray(groups, dtype=np.int64)
        self.group_scales = None if group_scales is None else np.asarray(group_scales, float)

    @property
    def n_features(self) -> int:
        return int(self.offset.size)

    def transform(self, X) -> np.ndarray:
        """Map descriptor vectors into the search space.

        Parameters
        ----------
        X : ndarray of shape (n, n_features) or (n_features,)

        Returns
        -------
        ndarray of shape (n, n_out), float32
            float32, as the index stores them (the map is computed in float64).
        """
        A = check_array("X", X, ndim=(1, 2), finite=True, dtype=np.float64)
        A = A[None, :] if A.ndim == 1 else A
        if A.shape[1] != self.n_features:
            raise ValueError(f"X must have {self.n_features} features per row; got {A.shape[1]}")
        Z = A - self.offset
        if self.matrix is not None:
            Z = Z @ self.matrix
        if self.groups is not None:
            for k, scale in enumerate(self.group_scales):
                cols = self.groups == k
                n = np.linalg.norm(Z[:, cols], axis=1, keepdims=True)
                # a zero vector stays zero, as the matcher's _unit leaves it
                Z[:, cols] *= scale / np.where(n > 0, n, 1.0)
        return Z.astype(np.float32)


def search_space(matcher) -> SearchSpace:
    """The map that turns a fitted matcher's score into an inner product or L2 search.

    Parameters
    ----------
    matcher : EuclideanMatcher, CosineMatcher or WithinScatterMatcher
        Fitted.

    Returns
    -------
    SearchSpace
        Brute-force search over ``space.transform(gallery_X)`` with ``space.metric``
        ranks the gallery as ``matcher.score`` does, and its scores are the matcher's.
    """
    from recognition._estimator import check_fitted
    from recognition._matchers import CosineMatcher, EuclideanMatcher, WithinScatterMatcher

    if not isinstance(matcher, EuclideanMatcher | CosineMatcher | WithinScatterMatcher):
        raise ValueError(
            "matcher must be a EuclideanMatcher, CosineMatcher or WithinScatterMatcher; "
            f"got {type(matcher).__name__}"
        )
    check_fitted(matcher)
    d = matcher.n_features_in_
    if isinstance(matcher, EuclideanMatcher):
        return SearchSpace("l2", np.zeros(d))
    if isinstance(matcher, CosineMatcher):
        return SearchSpace("ip", matcher.mean_, groups=np.zeros(d, np.int64), group_scales=[1.0])
    return SearchSpace(
        "ip",
        matcher.mean_,
        matrix=matcher.transforms_,
        groups=matcher.group_index_,
        group_scales=np.sqrt(matcher.group_weights_),
    )


def _check_vectors(name, X, dim=None) -> np.ndarray:
    A = check_array(name, X, ndim=(1, 2), finite=True)
    A = A[None, :] if A.ndim == 1 else A
    if dim is not None and A.shape[1] != dim:
        raise ValueError(
            f"{name} must have {dim} columns (the index's dimension); got {A.shape[1]}"
        )
    return np.ascontiguousarray(A, dtype=np.float32)


def _check_ids(ids, n) -> np.ndarray:
    arr = np.asarray(ids)
    if arr.shape != (n,) or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(
            f"ids must be {n} integers (one per row of X); got {arr.dtype} {arr.shape}"
        )
    arr = arr.astype(np.int64)
    if np.unique(arr).size != n:
        raise ValueError("ids must be unique; got repeated ids")
    return arr


def _check_remove_ids(ids) -> np.ndarray:
    arr = np.asarray(ids)
    if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"ids must be a 1-D array of integers; got {arr.dtype} {arr.shape}")
    return np.unique(arr.astype(np.int64))


def _check_k(k) -> int:
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
        raise ValueError(f"k must be an integer >= 1; got {k!r}")
    return int(k)


def _exact_scores(metric, Q, V) -> np.ndarray:
    """float64 scores of every query (nq, d) against every vector (nv, d)."""
    Q = Q.astype(np.float64)
    V = V.astype(np.float64)
    if metric == "ip":
        return Q @ V.T
    d2 = (Q * Q).sum(1)[:, None] + (V * V).sum(1)[None, :] - 2.0 * Q @ V.T
    return -np.sqrt(np.maximum(d2, 0.0))


def _rerank(metric, q, V, rows, k):
    """The best ``k`` of the candidate ``rows`` of ``V`` for one query, by the exact score.

    Returns (positions into ``rows``, scores), best first; ties by candidate order.
    """
    s = _exact_scores(metric, q[None, :], V[rows])[0]
    best = np.argsort(-s, kind="stable")[:k]
    return best, s[best]


class _Store:
    """Vectors and their ids in one growing float32 matrix (amortised doubling)."""

    def __init__(self, dim):
        self.dim = int(dim)
        self.X = np.zeros((0, self.dim), np.float32)
        self.ids = np.zeros(0, np.int64)
        self.n = 0

    def add(self, X, ids):
        clash = np.isin(ids, self.ids[: self.n])
        if clash.any():
            raise ValueError(f"ids already in the index: {ids[clash][:5].tolist()}")
        need = self.n + X.shape[0]
        if need > self.X.shape[0]:
            cap = max(need, 2 * self.X.shape[0], 1024)
            X2 = np.zeros((cap, self.dim), np.float32)
            X2[: self.n] = self.X[: self.n]
            ids2 = np.zeros(cap, np.int64)
            ids2[: self.n] = self.ids[: self.n]
            self.X.fill(0.0)  # the old buffer held the vectors too
            self.X, self.ids = X2, ids2
        self.X[self.n : need] = X
        self.ids[self.n : need] = ids
        self.n = need

    def rows_of(self, ids) -> np.ndarray:
        live = self.ids[: self.n]
        hit = np.isin(ids, live)
        if not hit.all():
            raise ValueError(f"ids not in the index: {ids[~hit][:5].tolist()}")
        return np.flatnonzero(np.isin(live, ids))

    def remove(self, ids):
        rows = self.rows_of(ids)
        keep = np.ones(self.n, bool)
        keep[rows] = False
        m = int(keep.sum())
        self.X[:m] = self.X[: self.n][keep]
        self.ids[:m] = self.ids[: self.n][keep]
        self.X[m : self.n] = 0.0  # the freed rows must not keep the erased vectors
        self.ids[m : self.n] = 0
        self.n = m

    def nbytes(self) -> int:
        return int(self.X.nbytes + self.ids.nbytes)


class BruteForceIndex:
    """Exact search: every stored vector scored by BLAS in float32 blocks, then re-scored.

    Each block of ``block_rows`` stored vectors is scored against a chunk of queries in
    float32 (memory bounded by ``query_chunk x block_rows`` scores); each block's best
    ``2 k`` per query are re-scored in float64, and the best ``k`` of those returned.

    Parameters
    ----------
    metric : {"ip", "l2"}
        ``"ip"``: score ``<q, x>``; ``"l2"``: score ``-||q - x||``.
    block_rows : int
        Stored vectors scored at a time.
    query_chunk : int
        Queries scored at a time.

    Attributes
    ----------
    dim_ : int
        Vector length, from ``fit``.
    """

    def __init__(self, metric="ip", block_rows=65536, query_chunk=256):
        self.metric = check_option("metric", metric, METRICS)
        if int(block_rows) < 1 or int(query_chunk) < 1:
            raise ValueError(
                f"block_rows and query_chunk must be >= 1; got {block_rows}, {query_chunk}"
            )
        self.block_rows = int(block_rows)
        self.query_chunk = int(query_chunk)
        self._store = None

    # ------------------------------------------------------------ contents
    def fit(self, X, ids):
        """Replace the contents with ``X``.

        Parameters
        ----------
        X : ndarray of shape (n, dim)
            Vectors in the search space (stored as float32).
        ids : array_like of int, shape (n,)
            Unique id of every row (a template's id; the caller maps ids to subjects).

        Returns
        -------
        self
        """
        A = _check_vectors("X", X)
        i = _check_ids(ids, A.shape[0])
        if self._store is not None:
            self._store.X.fill(0.0)
        self.dim_ = int(A.shape[1])
        self._store = _Store(self.dim_)
        self._store.add(A, i)
        return self

    def add(self, X, ids):
        """Add vectors ``X`` of shape (n, dim_) with new unique ``ids``; returns self."""
        self._fitted()
        A = _check_vectors("X", X, self.dim_)
        self._store.add(A, _check_ids(ids, A.shape[0]))
        return self

    def remove(self, ids):
        """Take the vectors of ``ids`` out of the index (their memory is overwritten)."""
        self._fitted()
        self._store.remove(_check_remove_ids(ids))
        return self

    def __len__(self) -> int:
        return 0 if self._store is None else self._store.n

    @property
    def ids_(self) -> np.ndarray:
        """The stored ids, shape (n,)."""
        self._fitted()
        return self._store.ids[: self._store.n].copy()

    def memory_bytes(self) -> int:
        """Bytes held by the stored vectors and ids (with the growth reserve)."""
        return 0 if self._store is None else self._store.nbytes()

    # ------------------------------------------------------------- search
    def search(self, Q, k):
        """The ``k`` best stored vectors of every query.

        Parameters
        ----------
        Q : ndarray of shape (nq, dim_) or (dim_,)
        k : int
            At most ``len(self)`` are returned.

        Returns
        -------
        ids : ndarray of shape (nq, min(k, len(self))), int64
            Best first; equal scores in storage order.
        scores : ndarray of shape (nq, min(k, len(self))), float64
            The exact score of each.
        """
        self._fitted()
        Qa = _check_vectors("Q", Q, self.dim_)
        k = min(_check_k(k), len(self))
        if k == 0:
            raise ValueError("the index is empty: add vectors before searching")
        st = self._store
        out_i = np.empty((Qa.shape[0], k), np.int64)
        out_s = np.empty((Qa.shape[0], k), np.float64)
        m = min(2 * k, st.n)
        for q0 in range(0, Qa.shape[0], self.query_chunk):
            Qc = Qa[q0 : q0 + self.query_chunk]
            cand = []
            for b0 in range(0, st.n, self.block_rows):
                Xb = st.X[b0 : min(b0 + self.block_rows, st.n)]
                S = Qc @ Xb.T
                if self.metric == "l2":
                    # -||q - x||^2 up to the query's own norm, which does not change its ranking
                    S = 2.0 * S - (Xb * Xb).sum(1)[None, :]
                mb = min(m, Xb.shape[0])
                top = np.argpartition(-S, mb - 1, axis=1)[:, :mb] if mb < Xb.shape[0] else None
                cand.append(
                    np.broadcast_to(np.arange(Xb.shape[0]), S.shape) + b0
                    if top is None
                    else top + b0
                )
            rows = np.concatenate(cand, axis=1)
            for j in range(Qc.shape[0]):
                r = np.sort(rows[j])  # storage order, so ties keep it
                best, s = _rerank(self.metric, Qc[j], st.X, r, k)
                out_i[q0 + j] = st.ids[r[best]]
                out_s[q0 + j] = s
        return out_i, out_s

    def _fitted(self):
        if self._store is None:
            raise ValueError(f"this {type(self).__name__} is not fitted: call fit(X, ids) first")


class HNSWIndex:
    """Approximate search by FAISS's HNSW graph, then exact re-ranking of a shortlist.

    The graph (``faiss.IndexHNSWFlat``) proposes ``rerank * k`` candidates per query;
    they are re-scored exactly (float64) and the best ``k`` returned, so a result's score
    is always exact and only a true neighbour missing from the shortlist is lost.

    FAISS cannot delete graph nodes: ``remove`` overwrites the removed vectors in the
    graph's own storage (zeros for ``"ip"``, a far-away point for ``"l2"``: the data is
    gone), excludes them from every search, and
    rebuilds the graph from the live vectors once more than ``max_removed`` of its nodes
    are removed ones (dead nodes still route searches, but too many of them lengthen
    the walk).

    Parameters
    ----------
    metric : {"ip", "l2"}
    M : int
        Graph degree (FAISS's ``M``; 2 M links on the base layer).
    ef_construction : int
        Candidate list length while building.
    ef_search : int
        Candidate list length while searching; raised to ``rerank * k`` when smaller.
    rerank : int
        Shortlist length as a multiple of ``k``.
    max_removed : float
        Share of removed nodes in ``(0, 1]`` that triggers a rebuild.
    """

    def __init__(
        self, metric="ip", M=32, ef_construction=100, ef_search=128, rerank=10, max_removed=0.2
    ):
        self.metric = check_option("metric", metric, METRICS)
        for name, v in (
            ("M", M),
            ("ef_construction", ef_construction),
            ("ef_search", ef_search),
            ("rerank", rerank),
        ):
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1; got {v!r}")
        if not 0.0 < float(max_removed) <= 1.0:
            raise ValueError(f"max_removed must be in (0, 1]; got {max_removed}")
        self.M = int(M)
        self.ef_construction = int(ef_construction)
        self.ef_search = int(ef_search)
        self.rerank = int(rerank)
        self.max_removed = float(max_removed)
        self._index = None

    def _new_graph(self):
        import faiss

        kind = faiss.METRIC_INNER_PRODUCT if self.metric == "ip" else faiss.METRIC_L2
        index = faiss.IndexHNSWFlat(self.dim_, self.M, kind)
        index.hnsw.efConstruction = self.ef_construction
        return index

    def _xb(self) -> np.ndarray:
        """A view of the graph's stored vectors, shape (n_nodes, dim_)."""
        import faiss

        flat = faiss.downcast_index(self._index.storage)
        n = self._index.ntotal
        if n == 0:
            return np.zeros((0, self.dim_), np.float32)
        return faiss.rev_swig_ptr(flat.get_xb(), n * self.dim_).reshape(n, self.dim_)

    def _dead_value(self) -> float:
        # What a removed vector is overwritten with. For "ip", zeros score 0, below the
        # scores of the near neighbours a search walks among. For "l2", zeros would sit at
        # the data's centre, closer to a query than its true neighbours, and crowd the
        # candidate list; a point at a huge distance is never walked through instead
        # (coordinates 1e15 / sqrt(dim): a squared distance near 1e30, beyond any real
        # one and below float32's 3e38).
        return 0.0 if self.metric == "ip" else 1e15 / np.sqrt(self.dim_)

    def fit(self, X, ids):
        """Build the graph over ``X`` (n, dim) with unique integer ``ids``; returns self."""
        A = _check_vectors("X", X)
        i = _check_ids(ids, A.shape[0])
        if self._index is not None:
            self._xb().fill(0.0)
        self.dim_ = int(A.shape[1])
        self._index = self._new_graph()
        self._node_ids = np.zeros(0, np.int64)
        self._alive = np.zeros(0, bool)
        self._append(A, i)
        return self

    def _append(self, A, ids):
        self._index.add(A)
        self._node_ids = np.concatenate([self._node_ids, ids])
        self._alive = np.concatenate([self._alive, np.ones(ids.size, bool)])

    def add(self, X, ids):
        """Add vectors of shape (n, dim_) with new unique ``ids``; returns self."""
        self._fitted()
        A = _check_vectors("X", X, self.dim_)
        i = _check_ids(ids, A.shape[0])
        clash = np.isin(i, self._node_ids[self._alive])
        if clash.any():
            raise ValueError(f"ids already in the index: {i[clash][:5].tolist()}")
        self._append(A, i)
        return self

    def remove(self, ids):
        """Take the vectors of ``ids`` out: zeroed in storage, never returned; returns self."""
        self._fitted()
        i = _check_remove_ids(ids)
        live = self._node_ids[self._alive]
        hit = np.isin(i, live)
        if not hit.all():
            raise ValueError(f"ids not in the index: {i[~hit][:5].tolist()}")
        nodes = np.flatnonzero(self._alive & np.isin(self._node_ids, i))
        self._xb()[nodes] = self._dead_value()
        self._alive[nodes] = False
        if (~self._alive).mean() > self.max_removed:
            xb = self._xb()
            keep = np.flatnonzero(self._alive)
            A = np.array(xb[keep])
            kept_ids = self._node_ids[keep]
            xb.fill(0.0)
            self._index = self._new_graph()
            self._node_ids = np.zeros(0, np.int64)
            self._alive = np.zeros(0, bool)
            self._append(A, kept_ids)
        return self

    def __len__(self) -> int:
        return 0 if self._index is None else int(self._alive.sum())

    @property
    def ids_(self) -> np.ndarray:
        self._fitted()
        return self._node_ids[self._alive].copy()

    def memory_bytes(self) -> int:
        """Bytes of the graph (links, offsets, levels) and its stored vectors, as FAISS
        holds them, plus this class's id and liveness arrays."""
        if self._index is None:
            return 0
        h = self._index.hnsw
        graph = h.neighbors.size() * 4 + h.offsets.size() * 8 + h.levels.size() * 4
        vectors = self._index.ntotal * self.dim_ * 4
        return int(graph + vectors + self._node_ids.nbytes + self._alive.nbytes)

    def search(self, Q, k):
        """The ``k`` best live vectors of every query (approximate shortlist, exact scores).

        Parameters
        ----------
        Q : ndarray of shape (nq, dim_) or (dim_,)
        k : int

        Returns
        -------
        ids : ndarray of shape (nq, min(k, len(self))), int64
            Best first. A row has -1 (score -inf) in its tail if the graph proposed fewer
            than k live candidates.
        scores : ndarray of shape (nq, min(k, len(self))), float64
        """
        import faiss

        self._fitted()
        Qa = _check_vectors("Q", Q, self.dim_)
        k = min(_check_k(k), len(self))
        if k == 0:
            raise ValueError("the index is empty: add vectors before searching")
        short = min(self.rerank * k, len(self))
        params = faiss.SearchParametersHNSW()
        params.efSearch = max(self.ef_search, short)
        if not self._alive.all():
            bits = np.packbits(self._alive, bitorder="little")
            params.sel = faiss.IDSelectorBitmap(self._alive.size, faiss.swig_ptr(bits))
        _, nodes = self._index.search(Qa, short, params=params)
        xb = self._xb()
        out_i = np.full((Qa.shape[0], k), -1, np.int64)
        out_s = np.full((Qa.shape[0], k), -np.inf)
        for j in range(Qa.shape[0]):
            r = nodes[j][nodes[j] >= 0]
            best, s = _rerank(self.metric, Qa[j], xb, r, k)
            out_i[j, : best.size] = self._node_ids[r[best]]
            out_s[j, : best.size] = s
        return out_i, out_s

    def _fitted(self):
        if self._index is None:
            raise ValueError(f"this {type(self).__name__} is not fitted: call fit(X, ids) first")
