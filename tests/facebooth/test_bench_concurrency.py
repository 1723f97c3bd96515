"""``facebooth bench concurrency``: booth and operator processes on one gallery lose nothing.

Small runs (a few spawned processes, a few walkers, a timeout) on a fresh SQLite file and,
when ``FACEBOOTH_TEST_POSTGRES_URL`` is set, on a fresh PostgreSQL schema.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np

from facebooth.cli._main import main
from gallery_db import CaptureData, Gallery, TemplateData
from tests.gallery_db._backends import _postgres_admin, db_url  # noqa: F401  (fixtures)

OPERATION_KEYS = {"requested", "stored", "lost", "duplicated", "errors", "p50_s", "p95_s"}


def test_bench_concurrency_loses_nothing(db_url, capsys):  # noqa: F811
    argv = ["bench", "concurrency", "--booths", "2", "--operators", "1", "--walkers", "6"]
    code = main([*argv, "--db", db_url, "--timeout", "120", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {
        "requested",
        "stored",
        "lost",
        "duplicated",
        "errors",
        "p50_s",
        "p95_s",
        "operations",
        "workload",
        "environment",
    }
    assert out["requested"] == {
        "enroll": 6,
        "identify": 6,
        "delete": 1,  # walker 3 asks to be erased
        "list": out["operations"]["list"]["requested"],
        "show": out["operations"]["show"]["requested"],
    }
    assert out["stored"]["enroll"] == 6 and out["stored"]["identify"] == 6
    assert out["stored"]["delete"] == 1
    assert (out["lost"], out["duplicated"], out["errors"]) == (0, 0, 0), out["error_examples"]
    assert out["timed_out"] is False and out["crashed_processes"] == 0
    for op, row in out["operations"].items():
        assert set(row) == OPERATION_KEYS, op
    for op in ("enroll", "identify", "delete", "list"):
        row = out["operations"][op]
        assert 0 < row["p50_s"] <= row["p95_s"] < 120
    assert out["operations"]["list"]["stored"] is None  # reads store nothing
    assert "no face reconstruction" in out["workload"]
    assert out["environment"]["cpu_count"] >= 1
    assert code == 0
    with Gallery(db_url) as g:  # the bench's own rows are what it reported
        assert g.count_subjects() == 5
        assert g.stats().events == {"identify": 6}


def test_bench_concurrency_default_gallery_is_a_fresh_sqlite_file(capsys):
    argv = ["bench", "concurrency", "--booths", "1", "--operators", "1", "--walkers", "2"]
    assert main([*argv, "--timeout", "60"]) == 0
    summary = capsys.readouterr().out.splitlines()
    assert summary[0].startswith("sqlite: 1 booths, 1 operators, 2 walkers in ")
    assert summary[0].endswith(": lost 0, duplicated 0, errors 0")


def test_bench_concurrency_refuses_a_gallery_in_use(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'in-use.sqlite'}"
    with Gallery(url, create=True) as g:
        vector = np.ones(18, np.float32)
        template = TemplateData("normals", "v1", vector)
        g.enroll("alice", [CaptureData(hashlib.sha256(b"a").hexdigest(), "rig", [template])])
    assert main(["bench", "concurrency", "--walkers", "2", "--db", url]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        "facebooth bench: error: bench concurrency needs an empty gallery (it counts every "
        f"row afterwards); sqlite:///{tmp_path / 'in-use.sqlite'} has 1 subjects and 0 events"
    )
