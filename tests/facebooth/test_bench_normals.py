"""facebooth bench normals: one small run reports the issue's schema with honest figures."""

from __future__ import annotations

import copy
import json

import pytest

from facebooth.cli._main import main
from tests.facebooth._usage import usage_error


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
    assert set(report["time_s_interleaved"]) == methods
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


def _pushed(report, **changes):
    """The report with some figures changed, its targets judged again."""
    from facebooth.bench._normals import _meets

    payload = copy.deepcopy(report)
    for key, value in changes.items():
        if key == "ebps_error":
            payload["angular_error_deg"]["ebps"]["mean"] = value
        elif key == "lookup":
            payload["lookup_error_deg"]["mean"] = value
        else:
            payload[key] = value
    return _meets(payload, "ebps", "ratio_ebps_to_woodham")


@pytest.mark.parametrize("side", [1 - 1e-6, 1 + 1e-6])
def test_a_target_flag_flips_when_its_figure_passes_it(report, side):
    from facebooth.bench._normals import (
        TARGET_ERROR_RATIO,
        TARGET_LOOKUP_DEG,
        TARGET_TIME_RATIO,
    )

    a = report["angular_error_deg"]
    worst_baseline = min(a["woodham"]["mean"], a["photoface"]["mean"])
    met = side < 1
    assert _pushed(report, ebps_error=side * TARGET_ERROR_RATIO * worst_baseline)["error"] == met
    assert _pushed(report, ratio_ebps_to_woodham=side * TARGET_TIME_RATIO)["time"] == met
    assert _pushed(report, lookup=side * TARGET_LOOKUP_DEG)["lookup"] == (
        met and report["lookup_error_deg_float32"]["mean"] <= TARGET_LOOKUP_DEG
    )
    good = dict(ebps_error=0.0, ratio_ebps_to_woodham=0.0, lookup=0.0)
    assert _pushed(report, **good)["all"] == (
        report["lookup_error_deg_float32"]["mean"] <= TARGET_LOOKUP_DEG
    )
    assert not _pushed(report, **{**good, "ratio_ebps_to_woodham": 2 * TARGET_TIME_RATIO})["all"]


def test_usage_errors(capsys):
    assert "--walkers" in usage_error(capsys, ["bench", "normals", "--walkers", "0"])
    assert "--table-size" in usage_error(capsys, ["bench", "normals", "--table-size", "10"])
