"""facebooth bench render: one tiny run reports its schema."""

from __future__ import annotations

import json

from facebooth.bench._dispatch import BENCH_TARGETS
from facebooth.cli._main import main
from tests.facebooth._usage import usage_error


def test_bench_render_one_walker(capsys):
    assert "render" in BENCH_TARGETS
    code = main(["bench", "render", "--walkers", "1", "--repeats", "1", "--json"])
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["size"] == [480, 640]
    assert doc["walkers"] == 1
    for key in ("render_walker_s", "render_walker_still_s"):
        assert set(doc[key]) == {"median", "max"}
        assert doc[key]["median"] <= doc[key]["max"]  # the worst walker is no faster
    assert doc["environment"]["blas_threads"] == 1


def test_bench_render_summary_and_usage_errors(capsys):
    assert main(["bench", "render", "--walkers", "1", "--repeats", "1"]) == 0
    out = capsys.readouterr().out.strip()
    assert len(out.splitlines()) == 1 and out.startswith("render 640x480, 1 walkers: moving ")
    assert "--walkers" in usage_error(capsys, ["bench", "render", "--walkers", "0"])
    assert "--repeats" in usage_error(capsys, ["bench", "render", "--repeats", "0"])
