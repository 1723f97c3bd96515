"""``facebooth bench integrate``: the report's schema and figures on an analytic scene."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np

from facebooth.bench import _integrate as bench_integrate
from facebooth.cli._main import main
from tests.facebooth._usage import usage_error


def _scenes(seed, walkers):
    rng = np.random.default_rng(seed)
    h, w, r, s = 96, 128, 40.0, 0.5
    rows, cols = np.mgrid[0:h, 0:w].astype(float)
    x, y = cols - w / 2, -(rows - h / 2)
    mask = x**2 + y**2 < (0.9 * r) ** 2
    z = np.sqrt(np.clip(r**2 - x**2 - y**2, 1e-9, None))
    n = np.stack([x / r, y / r, z / r], axis=-1)
    n[~mask] = np.nan
    truth = SimpleNamespace(normals=n, height_mm=np.where(mask, z * s, np.nan), mm_per_pixel=s)
    for _ in range(walkers):
        noisy = n + 0.02 * rng.standard_normal(n.shape)
        noisy /= np.linalg.norm(noisy, axis=-1, keepdims=True)
        yield bench_integrate.Scene(noisy, mask, np.ones(mask.shape), truth)


def test_bench_integrate_report(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(bench_integrate, "_scenes", _scenes)
    argv = ["bench", "integrate", "--walkers", "2", "--repeats", "1", "--json"]
    code = main([*argv, "--out", str(tmp_path)])
    assert code == 0
    for name in ("walker1_error_poisson.png", "walker1_height_relief.png", "walker0_mesh.ply"):
        assert (tmp_path / name).is_file()
    out = json.loads(capsys.readouterr().out)
    assert out["size"] == [96, 128]
    assert set(out["time_s"]) == {"frankot_chellappa", "poisson"}
    rmse = out["height_rmse_mm"]
    # a masked sphere: FC's periodic solution bends it, the Poisson solve does not
    assert rmse["poisson"] < 0.5 * rmse["frankot_chellappa"]
    assert out["height_rmse_mm_true_normals"]["poisson"] < rmse["poisson"]
    assert out["environment"]["blas_threads"] == 1
    assert len(out["per_walker"]) == 2


def test_height_rmse_removes_one_offset_per_component():
    truth = np.zeros((4, 6))
    est = truth.copy()
    est[:, :2] += 5.0
    est[:, 4:] -= 2.0
    mask = np.ones((4, 6), bool)
    mask[:, 2:4] = False
    assert bench_integrate.height_rmse_mm(est, truth, mask) == 0.0
    mask[:, 2] = True  # joins the left part to nothing new; still two components
    est[:, 2] = 5.0
    assert bench_integrate.height_rmse_mm(est, truth, mask) == 0.0


def test_bench_integrate_bad_usage(capsys):
    assert "--walkers" in usage_error(capsys, ["bench", "integrate", "--walkers", "0"])
    assert "--repeats" in usage_error(capsys, ["bench", "integrate", "--repeats", "0"])
