"""``facebooth db`` and ``facebooth gallery`` through ``facebooth.cli._main.main``, on both backends."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facebooth.cli._main import main
from gallery_db import Gallery, head_revision, make_engine, revision_history, upgrade
from tests.gallery_db import _backends
from tests.gallery_db._helpers import KIND, VERSION, capture

_postgres_admin = _backends._postgres_admin
db_url = _backends.db_url


@pytest.fixture
def filled(db_url, tmp_path):
    """A gallery with two subjects (one with a stored file) and an identify event."""
    rng = np.random.default_rng(0)
    with Gallery(db_url, create=True, data_dir=tmp_path / "files") as g:
        path = g.file_path("ann", "normals.png")
        path.write_bytes(b"png")
        g.enroll(
            "ann", [capture(rng, "ann-0", session="0", files={"normals_png": path})], name="Ann"
        )
        g.enroll("ben", [capture(rng, "ben-0"), capture(rng, "ben-1")])
        g.record_identification([("ann", 0.9), ("ben", 0.2)], decision="known", threshold=0.5)
        g.store_calibration("rig-a", 6, {"c": np.zeros(3)})
    return db_url, path


def _json(capsys):
    return json.loads(capsys.readouterr().out)


def test_db_upgrade_and_current(db_url, capsys):
    assert main(["db", "upgrade", "--db", db_url, "--json"]) == 0
    out = _json(capsys)
    assert (out["from"], out["to"], out["changed"]) == (None, head_revision(), True)
    assert main(["db", "upgrade", "--db", db_url]) == 0
    assert "already at schema revision" in capsys.readouterr().out
    assert main(["db", "current", "--db", db_url, "--json"]) == 0
    out = _json(capsys)
    assert out["revision"] == out["head"] == head_revision() and out["up_to_date"]
    assert main(["db", "history", "--json"]) == 0
    assert [r["revision"] for r in _json(capsys)["revisions"]] == [r for r, _ in revision_history()]


def test_db_current_on_an_old_schema_and_gallery_refusal(db_url, capsys):
    first = revision_history()[0][0]
    engine = make_engine(db_url)
    upgrade(engine, first)
    engine.dispose()
    assert main(["db", "current", "--db", db_url, "--json"]) == 0
    out = _json(capsys)
    assert out["revision"] == first and not out["up_to_date"]
    assert main(["gallery", "list", "--db", db_url]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "run `facebooth db upgrade" in err
    assert main(["db", "upgrade", "--db", db_url]) == 0
    assert f"from {first} to revision {head_revision()}" in capsys.readouterr().out


def test_missing_sqlite_database(tmp_path, capsys):
    path = tmp_path / "none.sqlite"
    assert main(["gallery", "stats", "--db", str(path)]) == 1
    assert f"no gallery database at {path}" in capsys.readouterr().err
    assert main(["db", "current", "--db", str(path)]) == 1
    assert not path.exists()


def test_gallery_list_show_stats(filled, capsys):
    db_url, _ = filled
    assert main(["gallery", "list", "--db", db_url, "--json"]) == 0
    out = _json(capsys)
    assert out["total"] == 2
    assert [(s["subject_id"], s["n_captures"]) for s in out["subjects"]] == [("ann", 1), ("ben", 2)]
    assert main(["gallery", "list", "--db", db_url, "--limit", "1"]) == 0
    text = capsys.readouterr().out
    assert "ann" in text and "ben" not in text and "1 of 2 subjects" in text

    assert main(["gallery", "show", "ann", "--db", db_url, "--json"]) == 0
    out = _json(capsys)
    assert out["subject"]["name"] == "Ann"
    assert out["captures"][0]["templates"][0]["kind"] == KIND
    assert out["events"][0]["candidates"][0] == {"rank": 1, "subject_id": "ann", "score": 0.9}
    assert main(["gallery", "show", "ann", "--db", db_url]) == 0
    assert "candidate rank 1 score 0.9" in capsys.readouterr().out
    assert main(["gallery", "show", "nobody", "--db", db_url]) == 1
    assert "no subject 'nobody' in the gallery" in capsys.readouterr().err

    assert main(["gallery", "stats", "--db", db_url, "--json"]) == 0
    out = _json(capsys)
    assert (out["subjects"], out["captures"], out["calibrations"]) == (2, 3, 1)
    assert out["templates"][f"{KIND}:{VERSION}"]["count"] == 3
    assert out["events"] == {"identify": 1}
    assert "password" not in out["url"]


def test_gallery_delete(filled, capsys, monkeypatch):
    db_url, path = filled
    monkeypatch.setattr("sys.stdin.isatty", lambda: True, raising=False)
    assert main(["gallery", "delete", "ann", "--db", db_url]) == 2
    assert "add --yes to confirm" in capsys.readouterr().err
    assert path.exists()
    assert main(["gallery", "delete", "ann", "--db", db_url, "--yes", "--json"]) == 0
    out = _json(capsys)
    assert (out["subject_id"], out["captures"], out["candidate_entries"]) == ("ann", 1, 1)
    assert out["files_deleted"] == [str(path)]
    assert not path.exists()
    assert main(["gallery", "delete", "ann", "--db", db_url, "--yes"]) == 1
    assert "no subject 'ann'" in capsys.readouterr().err
    with Gallery(db_url) as g:
        assert [s.subject_id for s in g.subjects()] == ["ben"]
        assert [c.subject for c in g.events()[0].candidates] == ["ben"]
