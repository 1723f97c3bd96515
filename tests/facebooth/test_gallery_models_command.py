"""``facebooth gallery models | activate-model | stats`` with stored models, on both backends."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facebooth.cli._main import main
from gallery_db import Gallery
from tests.gallery_db import _backends

_postgres_admin = _backends._postgres_admin
db_url = _backends.db_url


@pytest.fixture
def with_models(db_url, tmp_path):
    with Gallery(db_url, create=True, data_dir=tmp_path / "files") as g:
        old = g.store_model("descriptor", "normals-pca-lda", "v/1", {"w": np.zeros((100, 30))})
        new = g.store_model("descriptor", "normals-pca-lda", "v/2", {"w": np.zeros(5, "<f4")})
        matcher = g.store_model("matcher", "within_scatter", "1", {}, meta={"params": {}})
    return db_url, old, new, matcher


def test_models_listing_and_activation(with_models, capsys):
    db_url, old, new, matcher = with_models
    assert main(["gallery", "models", "--db", db_url, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["models"]
    assert {m["id"] for m in out} == {old, new, matcher}
    by_id = {m["id"]: m for m in out}
    assert by_id[old]["nbytes"] == 100 * 30 * 8 and by_id[old]["array_shapes"] == {"w": [100, 30]}
    assert {m["id"] for m in out if m["active"]} == {new, matcher}

    assert main(["gallery", "models", "--db", db_url, "--kind", "matcher"]) == 0
    text = capsys.readouterr().out
    assert "within_scatter" in text and "normals-pca-lda" not in text
    assert "1 models of kind matcher" in text

    assert main(["gallery", "activate-model", str(old), "--db", db_url]) == 0
    assert f"model {old} (normals-pca-lda v/1) is the active descriptor model" in (
        capsys.readouterr().out
    )
    with Gallery(db_url) as g:
        assert g.active_model("descriptor").id == old
        assert g.active_model("matcher").id == matcher

    assert main(["gallery", "stats", "--db", db_url, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["models"] == 3 and out["active_models"] == {"descriptor": old, "matcher": matcher}
    assert main(["gallery", "stats", "--db", db_url]) == 0
    assert f"models 3, active: descriptor {old}, matcher {matcher}" in capsys.readouterr().out

    assert main(["gallery", "activate-model", "999", "--db", db_url]) == 1
    assert "no model 999 in the gallery" in capsys.readouterr().err
