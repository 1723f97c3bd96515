"""``facebooth eval reconstruct``: accuracy tables on synthetic walkers and on DiLiGenT."""

from __future__ import annotations

import json

from facebooth.cli._main import main
from tests.conftest import require_dataset


def test_eval_reconstruct_synthetic(capsys, tmp_path):
    argv = ["eval", "reconstruct", "--synthetic", "1", "--seed", "2", "--table-size", "2000"]
    assert main([*argv, "--no-real", "--json", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    syn = out["synthetic"]
    assert list(syn["objects"]) == ["walker0"] and syn["rejected"] == []
    row = syn["objects"]["walker0"]
    ang = row["angular_error"]
    assert set(ang["under_deg"]) == {"5", "10", "20"}
    assert ang["under_deg"]["5"] <= ang["under_deg"]["10"] <= ang["under_deg"]["20"]
    # EBPS on the synthetic skin: a few degrees, a height within a few mm
    assert 0.5 < ang["mean_deg"] < 6.0 and ang["median_deg"] <= ang["mean_deg"] + 0.5
    assert row["height_error_mm"]["remove"] == "offset"
    assert 0.1 < row["height_error_mm"]["rmse"] < 6.0
    assert row["angular_error_all_skin"]["pixels"] >= ang["pixels"]
    assert row["mask"]["face_kept"] > 0.5 and row["mask"]["non_face_fraction"] < 0.1
    assert syn["summary"]["mean_deg"] == ang["mean_deg"]
    assert "DiLiGenT skipped" in out["notes"][0]
    for name in ("walker0_angular_error.png", "walker0_height_error.png", "results.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert json.loads((tmp_path / "results.json").read_text())["synthetic"]["walkers"] == 1


def test_eval_reconstruct_diligent(datasets, capsys, tmp_path):
    require_dataset(datasets, "diligent_ball")
    require_dataset(datasets, "diligent_normals")
    argv = ["eval", "reconstruct", "--synthetic", "0", "--data", str(datasets), "--json"]
    assert main([*argv, "--objects", "cat", "cow", "--out", str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    ball = out["diligent_ball"]
    # EBPS calibrated on the ball's other checkerboard colour beats Woodham clearly
    assert ball["ebps"]["mean_deg"] < 2.5 < ball["woodham"]["mean_deg"]
    assert ball["ebps"]["under_deg"]["10"] > 0.9
    objects = out["diligent_normals"]["objects"]
    assert set(objects) == {"cat", "cow"}
    for name, row in objects.items():
        assert row["depth_error_mm"]["remove"] == "scale"
        assert 0 < row["made_mm"] < 1.0, name
        assert (tmp_path / f"{name}_depth_error.png").stat().st_size > 0
    assert (tmp_path / "diligent_ball_ebps_angular_error.png").stat().st_size > 0


def test_eval_reconstruct_refuses_bad_requests(datasets, capsys):
    require_dataset(datasets, "diligent_normals")
    assert main(["eval", "reconstruct", "--synthetic", "0", "--no-real"]) == 2
    assert "nothing to evaluate" in capsys.readouterr().err
    argv = ["eval", "reconstruct", "--synthetic", "0", "--objects", "teapot"]
    assert main([*argv, "--data", str(datasets)]) == 2
    assert "no such object" in capsys.readouterr().err
