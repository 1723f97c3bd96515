"""facebooth bench search: a small run reports its schema; bad sizes are usage errors."""

from __future__ import annotations

import json

import pytest

from facebooth.bench._dispatch import BENCH_TARGETS
from facebooth.bench._pgvector import unavailable
from facebooth.cli._main import main
from tests.facebooth._usage import usage_error

_SMALL = ["bench", "search", "--sizes", "2000", "--dim", "32", "--queries", "50", "--json"]
_SMALL_PG = [*_SMALL, "--ef-search", "100", "--pg-ef-search", "400"]


def _check_shape(doc, methods):
    assert set(doc["sizes"]) == {"2000"}
    size = doc["sizes"]["2000"]
    assert size["queries"] == 50
    assert size["brute_s"] > 0
    # one entry per ef_search measured on each approximate index
    assert {name.rsplit("_ef", 1)[0] for name in size["methods"]} == methods
    for m in size["methods"].values():
        assert {"query_s", "recall_at_1", "build_s", "memory_mb"} <= set(m)
        assert 0.0 <= m["recall_at_1"] <= 1.0
        assert m["query_s"] > 0 and m["build_s"] >= 0 and m["memory_mb"] > 0
    assert size["methods"]["brute"]["query_s"] == size["brute_s"]
    assert doc["best"] is None or doc["best"] in methods - {"brute"}
    assert doc["vectors"]["dim"] == 32
    assert doc["environment"]["blas_threads"] == 1


def test_bench_search_smoke(capsys):
    assert "search" in BENCH_TARGETS
    assert main([*_SMALL, "--pgvector", "none"]) == 0
    doc = json.loads(capsys.readouterr().out)
    _check_shape(doc, {"brute", "faiss_hnsw_rerank"})
    methods = doc["sizes"]["2000"]["methods"]
    # the default ef_search values, each at least the shortlist k' = 10 k
    assert sorted(m["params"]["ef_search"] for k, m in methods.items() if k != "brute") == [
        100,
        200,
        400,
    ]
    assert {m["params"]["k_prime"] for k, m in methods.items() if k != "brute"} == {100}
    # float32 vectors of 32 coordinates: the brute-force store is at least 2000 x 128 bytes
    assert doc["sizes"]["2000"]["methods"]["brute"]["memory_mb"] * 2**20 >= 2000 * 32 * 4


@pytest.mark.skipif(
    unavailable() is not None,
    reason=f"no PostgreSQL with pgvector (Debian 12 packages none): {unavailable()}",
)
def test_bench_search_pgvector(capsys):
    assert main([*_SMALL_PG, "--pgvector", "bundled"]) == 0
    doc = json.loads(capsys.readouterr().out)
    _check_shape(doc, {"brute", "faiss_hnsw_rerank", "pgvector_hnsw_rerank"})
    pg = doc["sizes"]["2000"]["methods"]["pgvector_hnsw_rerank_ef400"]
    assert pg["recall_at_1"] >= 0.9  # ef_search 400 over 2000 rows finds almost every top-1


def test_bench_search_usage_errors(capsys):
    assert "--sizes" in usage_error(capsys, ["bench", "search", "--sizes", "10,x"])
    assert "--ef-search" in usage_error(capsys, ["bench", "search", "--ef-search", "0"])
    assert "--dim" in usage_error(capsys, ["bench", "search", "--dim", "1"])
    code = main(["bench", "search", "--templates", "100", "--sizes", "1000", "--dim", "8"])
    assert code == 2
    assert "--sizes must not exceed --templates (100); got 1000" in capsys.readouterr().err
