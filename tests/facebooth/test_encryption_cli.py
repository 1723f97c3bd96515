"""``facebooth encryption`` and the erasure report of ``facebooth gallery delete``."""

from __future__ import annotations

import json

import numpy as np

from facebooth.cli._main import main
from gallery_db import Gallery, key_file
from tests.gallery_db._helpers import capture


def _gallery(tmp_path):
    db = str(tmp_path / "g.sqlite")
    rng = np.random.default_rng(0)
    with Gallery(db, create=True, data_dir=tmp_path / "files") as g:
        g.enroll("ann-1", [capture(rng, "ann")], name="Ann")
        g.enroll("ben-1", [capture(rng, "ben")])
        g.store_model(
            "descriptor", "normals-pca-lda", "v1", {"classes": np.array(["ann-1", "ben-1"])}
        )
        gallery_id = g.gallery_id
    return db, gallery_id


def test_gallery_delete_prints_an_erasure_report(tmp_path, capsys):
    db, _ = _gallery(tmp_path)
    assert main(["gallery", "delete", "ann-1", "--db", db, "--yes", "--rotate-key"]) == 0
    out = capsys.readouterr().out
    assert "destroyed its data key (1)" in out
    assert "replaced the master key" in out
    assert "pending: descriptor model 1 (normals-pca-lda v1) keeps the label 'ann-1'" in out
    assert main(["gallery", "delete", "ben-1", "--db", db, "--yes", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["data_keys_destroyed"] == 1 and report["models_with_label"]
    # without --rotate-key the master key stays, and the report says what is left to do
    assert not report["master_key_replaced"]
    assert any("facebooth encryption rotate" in line for line in report["pending"])


def test_init_status_and_rotate(tmp_path, capsys):
    db = str(tmp_path / "new.sqlite")
    assert main(["encryption", "init", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "created the gallery's master key file" in out and "back it up" in out
    assert main(["encryption", "status", "--db", db, "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    path = key_file(status["gallery_id"])
    secret = path.read_text().splitlines()[-1]
    assert status["key_source"] == str(path)
    assert main(["encryption", "rotate", "--db", db]) == 0
    out = capsys.readouterr().out
    assert "re-wrapped 2 data keys" in out and secret not in out  # the index and events keys
    assert path.read_text().splitlines()[-1] != secret


def test_a_missing_key_gives_one_line(tmp_path, capsys):
    db, gallery_id = _gallery(tmp_path)
    key_file(gallery_id).unlink()
    assert main(["gallery", "list", "--db", db]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no key file" in err and "master key" in err
    assert main(["encryption", "status", "--db", db]) == 1
    assert "MISSING" in capsys.readouterr().out
