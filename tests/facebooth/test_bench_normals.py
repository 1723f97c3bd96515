"""facebooth bench normals: one small run reports the issue's schema with honest figures."""

from __future__ import annotations

import json

import pytest

from facebooth.cli._main import main


@pytest.fixture(scope="module")
def report():
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(
            ["bench", "normals", "--walkers", "1", "--repeats", "1", "--table-size", "3000",
             "--json"]
        )  # fmt: skip
    assert code == 0
    return json.loads(out.getvalue())


def test_schema_and_figures(report):
    assert report["size"] == [480, 640] and report["walkers"] == 1
    methods = {"woodham", "photoface", "ebps", "ebps_near"}
    assert set(report["time_s"]) == methods and set(report["angular_error_deg"]) == methods
    assert all(t > 0 for t in report["time_s"].values())
    t = report["time_s"]
    assert report["ratio_ebps_to_woodham"] == pytest.approx(t["ebps"] / t["woodham"])
    ti = report["time_s_interleaved"]
    assert set(ti) == methods and all(v > 0 for v in ti.values())
    assert report["ratio_ebps_near_to_woodham_interleaved"] == pytest.approx(
        ti["ebps_near"] / ti["woodham"]
    )
    assert len(report["distance_m"]["photometric"]) == report["walkers"]
    a = {k: v["mean"] for k, v in report["angular_error_deg"].items()}
    # glossy skin: the example-based look-up beats the Lambertian baselines, and the near-
    # light correction beats the plain look-up
    assert a["ebps"] < a["woodham"] and a["ebps"] < a["photoface"]
    assert a["ebps_near"] < a["ebps"]
    assert report["lookup_error_deg"]["mean"] < 0.3
    assert report["lookup_error_deg_float32"]["mean"] < 0.3
    d = report["distance_m"]
    assert abs(d["photometric"][0] / d["true_skin_mean"][0] - 1) < 0.05
    assert report["environment"]["blas_threads"] == 1


def test_targets_follow_the_figures(report):
    a = {k: v["mean"] for k, v in report["angular_error_deg"].items()}
    for name, ratio in (
        ("ebps", "ratio_ebps_to_woodham"),
        ("ebps_near", "ratio_ebps_near_to_woodham"),
    ):
        m = report["meets_targets"][name]
        assert m["error_to_woodham"] == pytest.approx(a[name] / a["woodham"])
        assert m["error"] == (max(a[name] / a["woodham"], a[name] / a["photoface"]) <= 0.5)
        assert m["time"] == (report[ratio] <= 5.0)
        assert m["all"] == (m["error"] and m["time"] and m["lookup"])


def test_usage_errors(capsys):
    assert main(["bench", "normals", "--walkers", "0"]) == 2
    assert "--walkers" in capsys.readouterr().err
