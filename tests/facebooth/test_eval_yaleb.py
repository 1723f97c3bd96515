"""``facebooth eval yaleb`` on three subjects at a reduced resolution."""

import json

import pytest

from facebooth._cli import main
from tests.conftest import require_dataset

METHODS = {
    "correlation",
    "eigenfaces",
    "eigenfaces_wo3",
    "linear_subspace",
    "cones_attached",
    "cones_cast",
    "cones_cast_subspace",
}


def test_eval_yaleb_quick_run(datasets, tmp_path, capsys):
    root = require_dataset(datasets, "yaleb_cropped")
    out = tmp_path / "yaleb"
    code = main(
        ["eval", "yaleb", "--data", str(root), "--subjects", "1", "2", "3", "--size", "24", "21",
         "--rays", "40", "--dims", "9", "--json", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["subjects"] == 3 and result["train_subset"] == 1
    assert set(result["error_rate"]) == METHODS | {"cones_attached_l2", "cones_cast_l2"}
    for rates in result["error_rate"].values():
        assert set(rates) == {"2", "3", "4", "5"}
        assert all(0.0 <= r <= 1.0 for r in rates.values())
    assert result["counts"]["images_per_subset"] == {"1": 21, "2": 36, "3": 36, "4": 42, "5": 57}
    assert result["time_s"]["build_per_subject"] > 0 and result["time_s"]["classify_per_probe"] > 0
    assert result["environment"]["blas_threads"] == 1
    er = result["error_rate"]
    # the cones recognise near-frontal lights and beat correlation where the light is extreme
    assert er["cones_cast"]["2"] == 0.0 and er["cones_cast"]["3"] == 0.0
    assert er["cones_cast"]["5"] < er["correlation"]["5"]
    n_wrong = round(er["cones_cast"]["5"] * 57) + round(er["cones_cast"]["4"] * 42)
    assert len(result["failures"]["cones_cast"]) == n_wrong
    src = result["error_sources"]
    assert (
        src["errors"] == n_wrong == sum(src["by_subject"].values()) == sum(src["by_light"].values())
    )
    assert "Huber NNLS" in result["config"]["cone_distance"]
    assert "Where the cones_cast errors come from" in (out / "report.md").read_text()
    assert (out / "report.md").exists() and (out / "results.json").exists()
    if n_wrong:
        assert (out / "worst_cones_cast.png").exists()


def test_eval_yaleb_usage_errors(tmp_path, capsys):
    assert main(["eval", "yaleb", "--data", str(tmp_path), "--rays", "2"]) == 2
    assert "--rays must be at least 4" in capsys.readouterr().err
    assert main(["eval", "yaleb", "--data", str(tmp_path / "none")]) == 1
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize(
    "bad",
    [["--dims", "0"], ["--height-scale", "0"], ["--huber-threshold", "0"], ["--shortlist", "0"]],
)
def test_eval_yaleb_rejects_bad_options(tmp_path, capsys, bad):
    assert main(["eval", "yaleb", "--data", str(tmp_path), *bad]) == 2


def test_eval_yaleb_least_squares_variant(datasets, capsys):
    root = require_dataset(datasets, "yaleb_cropped")
    code = main(
        ["eval", "yaleb", "--data", str(root), "--subjects", "1", "2", "--size", "16", "14",
         "--rays", "20", "--dims", "5", "--loss", "l2", "--normals", "ps", "--json"]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["error_rate"]) == METHODS  # no robust variant keys without --loss huber
    assert result["config"]["cone_distance"] == "least-squares NNLS"
    assert result["config"]["surface"].endswith("cone normals from photometric stereo")
