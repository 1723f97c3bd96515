"""facebooth bench register: runs on one walker, reports the acceptance figure, writes PNGs."""

from __future__ import annotations

import json

from facebooth.cli._main import main
from tests.facebooth._usage import usage_error


def test_bench_register_one_walker(tmp_path, capsys):
    out = tmp_path / "png"
    code = main(
        ["bench", "register", "--walkers", "1", "--repeats", "1", "--out", str(out), "--json"]
    )
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    err = doc["mean_angular_error_deg"]
    # Registration must undo most of the motion damage, and plain intensity must not.
    assert err["registered"] < 0.5 * err["unregistered"]
    assert err["registered"] < err["intensity"]
    assert doc["ratio_registered_to_static"]["max"] < 1.3
    assert doc["registration_error_px"]["mean"] < 0.5
    assert doc["environment"]["blas_threads"] == 1
    assert (out / "walker00_angular_error_0-20deg.png").is_file()


def test_bench_register_usage_errors(capsys):
    assert "--walkers" in usage_error(capsys, ["bench", "register", "--walkers", "0"])
    assert "--max-shift" in usage_error(capsys, ["bench", "register", "--max-shift", "21"])
    assert "--max-scale" in usage_error(capsys, ["bench", "register", "--max-scale", "-0.01"])
