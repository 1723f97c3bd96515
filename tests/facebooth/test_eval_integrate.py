"""``facebooth eval integrate`` on one DiLiGenT object."""

from __future__ import annotations

import json

import pytest

from facebooth.cli._main import main
from tests.conftest import require_dataset
from tests.facebooth._usage import usage_error


def test_eval_integrate_json_and_maps(datasets, tmp_path, capsys):
    data = require_dataset(datasets, "diligent_normals")
    out = tmp_path / "out"
    code = main(
        [
            "eval",
            "integrate",
            "--data",
            str(data),
            "--objects",
            "cow",
            "--repeats",
            "1",
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    row = payload["objects"]["cow"]
    assert set(payload["objects"]) == {"cow"}
    assert 0 < row["made_mm"] < 1.5 * row["bini_made_mm"]
    assert row["made_mm"] < payload["baselines"]["poisson_smooth"]["cow"]["made_mm"]
    assert payload["environment"]["blas_threads"] == 1
    for name in ("cow_error.png", "cow_edge_weight.png", "cow_depth.png", "results.json"):
        assert (out / name).is_file()


def test_eval_integrate_unknown_object(datasets, capsys):
    data = require_dataset(datasets, "diligent_normals")
    assert main(["eval", "integrate", "--data", str(data), "--objects", "teapot"]) == 2
    assert "no such object" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--repeats", "0"]])
def test_eval_integrate_bad_usage(tmp_path, capsys, args):
    assert args[0] in usage_error(capsys, ["eval", "integrate", "--data", str(tmp_path), *args])
