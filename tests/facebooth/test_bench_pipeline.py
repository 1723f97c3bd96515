"""``facebooth bench pipeline``: the report's schema and figures on one synthetic walker."""

from __future__ import annotations

import json

import numpy as np

from facebooth.bench._pipeline import STAGES
from facebooth.cli._main import main


def test_bench_pipeline_report(capsys, tmp_path):
    argv = ["bench", "pipeline", "--walkers", "1", "--repeats", "1", "--table-size", "2000"]
    code = main([*argv, "--seed", "3", "--json", "--out", str(tmp_path)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["size"] == [480, 640] and out["walkers"] == 1
    t = out["time_s"]
    assert set(t) == {"photoface2010", "facebooth", "stages"}
    assert set(t["stages"]) == set(STAGES)
    assert all(v > 0 for v in t["stages"].values())
    # the stages are what the pipeline spends its time on
    assert sum(t["stages"].values()) <= t["facebooth"] * 1.05
    assert out["ratio_to_photoface2010"] == t["facebooth"] / t["photoface2010"]
    rmse = out["height_rmse_mm"]
    assert set(rmse) == {"photoface2010", "facebooth"}
    assert np.isfinite(list(rmse.values())).all()
    # EBPS normals, the weight mask and the weighted Poisson solve beat the 2010 pipeline
    assert rmse["facebooth"] < 0.6 * rmse["photoface2010"]
    assert 0.5 < out["mask"]["face_kept"] <= 1.0 and out["mask"]["non_face_fraction"] < 0.1
    assert out["environment"]["blas_threads"] == 1
    assert "offset" in out["error_metric"]
    assert out["profile"]["dominant_stage"] in STAGES
    for name in ("facebooth", "photoface2010"):
        assert (tmp_path / f"walker0_height_error_{name}.png").stat().st_size > 0
    assert (tmp_path / "walker0_overview.png").stat().st_size > 0


def test_bench_pipeline_refuses_bad_counts(capsys):
    assert main(["bench", "pipeline", "--walkers", "0"]) == 2
    assert "--walkers must be at least 1" in capsys.readouterr().err
