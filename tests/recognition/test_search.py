"""Search indexes: brute force exact, HNSW + re-ranking close to it, removal erases, and each
matcher's score is an inner-product (or L2) search after its map."""

from __future__ import annotations

import numpy as np
import pytest

from recognition import (
    BruteForceIndex,
    CosineMatcher,
    EuclideanMatcher,
    HNSWIndex,
    WithinScatterMatcher,
    search_space,
)


@pytest.fixture(autouse=True)
def _one_thread():
    # FAISS builds with every OpenMP thread; on a shared two-core machine idle threads spin
    # against the other jobs and a 1-second build takes 8. One thread, as the benches run.
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


def _exact(metric, Q, X):
    Q = Q.astype(np.float64)
    X = X.astype(np.float64)
    if metric == "ip":
        return Q @ X.T
    return -np.linalg.norm(Q[:, None, :] - X[None, :, :], axis=2)


@pytest.mark.parametrize("metric", ["ip", "l2"])
def test_brute_force_equals_a_plain_argsort(metric):
    rng = np.random.default_rng(1)
    X = rng.standard_normal((3000, 24)).astype(np.float32)
    Q = rng.standard_normal((40, 24)).astype(np.float32)
    ids = rng.permutation(10**6)[:3000]  # ids unrelated to storage order
    # blocks and query chunks smaller than the data, so both loops run several times
    index = BruteForceIndex(metric, block_rows=700, query_chunk=16).fit(X, ids)
    got_ids, got_s = index.search(Q, 7)
    S = _exact(metric, Q, X)
    order = np.argsort(-S, axis=1, kind="stable")[:, :7]
    np.testing.assert_array_equal(got_ids, ids[order])
    np.testing.assert_allclose(got_s, np.take_along_axis(S, order, axis=1), rtol=1e-12)
    assert got_s.dtype == np.float64 and got_ids.dtype == np.int64


def test_brute_force_k_larger_than_the_index_and_add():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((5, 8)).astype(np.float32)
    index = BruteForceIndex().fit(X[:3], [10, 11, 12])
    ids, _ = index.search(X[4], 10)
    assert ids.shape == (1, 3)
    index.add(X[3:], [13, 14])
    ids, s = index.search(X[4], 10)
    assert ids.shape == (1, 5) and ids[0, 0] == 14  # a vector's best inner product partner
    assert np.all(np.diff(s[0]) <= 0)


def test_errors_name_the_parameter():
    X = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="not fitted"):
        BruteForceIndex().search(X, 1)
    index = BruteForceIndex().fit(X, [0, 1, 2, 3])
    with pytest.raises(ValueError, match="ids must be unique"):
        BruteForceIndex().fit(X, [0, 0, 1, 2])
    with pytest.raises(ValueError, match="ids already in the index: \\[3\\]"):
        index.add(X[:1], [3])
    with pytest.raises(ValueError, match="Q must have 3 columns .*; got 2"):
        index.search(X[:, :2], 1)
    with pytest.raises(ValueError, match="k must be an integer >= 1; got 0"):
        index.search(X, 0)
    with pytest.raises(ValueError, match="ids not in the index: \\[9\\]"):
        index.remove([9])
    with pytest.raises(ValueError, match="metric must be one of 'ip', 'l2'; got 'cos'"):
        HNSWIndex("cos")
    with pytest.raises(ValueError, match="ef_search must be an integer >= 1"):
        HNSWIndex(ef_search=0)


@pytest.mark.parametrize("metric", ["ip", "l2"])
def test_hnsw_with_reranking_finds_the_brute_force_top1(metric):
    rng = np.random.default_rng(3)
    X = rng.standard_normal((5000, 64)).astype(np.float32)
    Q = rng.standard_normal((200, 64)).astype(np.float32)
    ids = np.arange(5000) * 7 + 3
    truth_ids, truth_s = BruteForceIndex(metric).fit(X, ids).search(Q, 10)
    got_ids, got_s = HNSWIndex(metric, M=16, ef_construction=64).fit(X, ids).search(Q, 10)
    assert np.mean(got_ids[:, 0] == truth_ids[:, 0]) >= 0.99
    # re-ranked scores are exact: wherever the top-1 agrees, so does its score
    same = got_ids[:, 0] == truth_ids[:, 0]
    np.testing.assert_allclose(got_s[same, 0], truth_s[same, 0], rtol=1e-12)


@pytest.mark.parametrize("kind", [BruteForceIndex, HNSWIndex])
@pytest.mark.parametrize("metric", ["ip", "l2"])
def test_remove_erases(kind, metric):
    rng = np.random.default_rng(4)
    X = rng.standard_normal((1500, 16)).astype(np.float32)
    ids = np.arange(1500)
    index = (kind(metric) if kind is BruteForceIndex else kind(metric, M=8)).fit(X, ids)
    # each vector's own best match is itself (ip: near enough for Gaussian vectors)
    gone = np.unique(index.search(X[:60], 1)[0][:, 0])
    index.remove(gone)
    assert len(index) == 1500 - gone.size
    assert not np.isin(gone, index.ids_).any()
    found, _ = index.search(X[:60], 20)
    assert not np.isin(found, gone).any()
    # the vectors themselves are gone from the index's memory, not only from results
    stored = index._store.X if kind is BruteForceIndex else index._xb()
    for v in X[gone]:
        assert not np.any(np.all(stored == v, axis=1))


def test_hnsw_rebuilds_after_many_removals_and_stays_exact():
    rng = np.random.default_rng(5)
    X = rng.standard_normal((2000, 16)).astype(np.float32)
    ids = np.arange(2000)
    index = HNSWIndex("ip", M=8, max_removed=0.1).fit(X, ids)
    index.remove(ids[:500])  # 25 % removed: above max_removed, the graph is rebuilt
    assert index._index.ntotal == 1500  # dead nodes no longer in the graph
    Q = rng.standard_normal((50, 16)).astype(np.float32)
    want, _ = BruteForceIndex("ip").fit(X[500:], ids[500:]).search(Q, 1)
    got, _ = index.search(Q, 1)
    assert np.mean(got[:, 0] == want[:, 0]) >= 0.98
    index.add(X[:10], ids[:10])  # removed ids may come back
    assert len(index) == 1510


def _population(seed=0):
    rng = np.random.default_rng(seed)
    d = 12
    ident = rng.normal(size=(60, d)) * np.linspace(3.0, 0.5, d)
    X = np.repeat(ident, 3, axis=0) + rng.normal(size=(180, d)) * np.linspace(0.2, 1.0, d)
    y = np.repeat(np.arange(60), 3)
    probes = ident[:20] + rng.normal(size=(20, d)) + 0.7  # off-centre, so the mean matters
    return X + 0.7, y, probes


@pytest.mark.parametrize(
    "matcher",
    [
        EuclideanMatcher(),
        CosineMatcher(),
        WithinScatterMatcher(),
        WithinScatterMatcher(groups=["normals"] * 8 + ["albedo"] * 4),
    ],
    ids=["euclidean", "cosine", "within_scatter", "within_scatter_groups"],
)
def test_each_matcher_is_a_search_after_its_map(matcher):
    X, y, P = _population()
    m = matcher.fit(X, y)
    space = search_space(m)
    G = space.transform(X)
    want = m.score(P, X)
    ids, scores = (
        BruteForceIndex(space.metric)
        .fit(G, np.arange(X.shape[0]))
        .search(space.transform(P), X.shape[0])
    )
    # the index's scores are the matcher's (float32 storage: 1e-6 relative)
    np.testing.assert_allclose(
        scores, np.take_along_axis(want, ids, axis=1), atol=2e-6 * np.abs(want).max()
    )
    # and its ranking is the matcher's, except between scores closer than that rounding
    top = np.argmax(want, axis=1)
    margin = np.sort(want, axis=1)[:, -1] - np.sort(want, axis=1)[:, -2]
    clear = margin > 1e-5 * np.abs(want).max()
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(ids[clear, 0], top[clear])


def test_search_space_refuses_other_matchers():
    with pytest.raises(ValueError, match="matcher must be a EuclideanMatcher"):
        search_space(object())
