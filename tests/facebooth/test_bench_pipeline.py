"""``facebooth bench pipeline``: the report's schema and figures on one synthetic walker."""

from __future__ import annotations

import json

import numpy as np
import pytest

from facebooth.bench._pipeline import STAGES
from facebooth.cli._main import main
from tests.facebooth._usage import usage_error


def test_bench_pipeline_report(capsys, tmp_path):
    argv = ["bench", "pipeline", "--walkers", "1", "--repeats", "1", "--table-size", "2000"]
    code = main([*argv, "--seed", "3", "--json", "--out", str(tmp_path)])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["size"] == [480, 640] and out["walkers"] == 1
    t = out["time_s"]
    assert set(t) == {"photoface2010", "facebooth", "stages"}
    assert set(t["stages"]) == set(STAGES)
    # the stages are what the pipeline spends its time on
    assert sum(t["stages"].values()) <= t["facebooth"] * 1.05
    rmse = out["height_rmse_mm"]
    assert set(rmse) == {"photoface2010", "facebooth"}
    assert np.isfinite(list(rmse.values())).all()
    # EBPS normals, the weight mask and the weighted Poisson solve beat the 2010 pipeline
    assert rmse["facebooth"] < 0.6 * rmse["photoface2010"]
    assert 0.5 < out["mask"]["face_kept"] <= 1.0 and out["mask"]["non_face_fraction"] < 0.1
    assert out["environment"]["blas_threads"] == 1
    walker = out["per_walker"][0]
    pixels = walker["evaluated_pixels"]
    assert 0 < pixels["common"] <= min(pixels["facebooth"], pixels["photoface2010"])
    assert out["profile"]["dominant_stage"] in STAGES
    for name in ("facebooth", "photoface2010"):
        assert (tmp_path / f"walker0_height_error_{name}.png").stat().st_size > 0
    assert (tmp_path / "walker0_overview.png").stat().st_size > 0


@pytest.mark.parametrize("bad", [["--walkers", "0"], ["--repeats", "0"], ["--table-size", "99"]])
def test_bench_pipeline_refuses_bad_counts(capsys, bad):
    assert bad[0] in usage_error(capsys, ["bench", "pipeline", *bad])


def test_photoface2010_heights_follow_the_face():
    from capture import SyntheticBooth
    from facebooth.booth._pipeline import uncrop
    from reconstruct import height_error_stats, photoface2010

    booth = SyntheticBooth(seed=3)
    fs, truth = booth.render_walker(0, 0, motion=False)
    height, mask, crop, _ = photoface2010(fs, booth.rig)
    assert height.shape == mask.shape == (crop.box[3], crop.box[2])
    assert np.isfinite(height[mask]).all()
    full = uncrop(height, crop.box, truth.height_mm.shape)
    region = truth.face_mask & uncrop(mask, crop.box, truth.height_mm.shape, fill=False)
    assert region.sum() > 0.5 * truth.face_mask.sum()
    # a flat height would err by the face's relief; the 2010 pipeline recovers its shape
    flat = height_error_stats(np.zeros_like(full), truth.height_mm, region)["rmse"]
    assert height_error_stats(full, truth.height_mm, region)["rmse"] < 0.5 * flat
