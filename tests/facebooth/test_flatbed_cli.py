"""``facebooth flatbed`` and ``facebooth bench flatbed`` end to end on simulated scans."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from capture import simulate_flatbed, write_scan
from facebooth.cli._main import main
from facebooth.outputs._flatbed import signed_to_rgb


@pytest.fixture(scope="module")
def scan_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scans")
    sim = simulate_flatbed((320, 320), alpha_deg=40.0, seed=2)
    paths = []
    for k in range(4):
        path = folder / f"scan_{k}.png"
        write_scan(path, sim.scans[k])
        paths.append(str(path))
    return sim, paths


def test_flatbed_command_writes_maps_and_report(scan_files, tmp_path, capsys):
    sim, paths = scan_files
    out = tmp_path / "out"
    code = main(["flatbed", *paths, "--alpha", "40", "--out", str(out), "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["corner_residual_px"]["rms"] < 0.5
    np.testing.assert_allclose(report["rotations_deg"], sim.rotations_deg, atol=0.1)
    assert 0 < report["mean_rms_residual"] < 0.02
    assert report["light_azimuth_check"]["agrees"]
    assert not any("--light-azimuth" in note for note in report["notes"])
    for key in ("register", "normals", "curvature", "height"):
        assert report["time_s"][key] >= 0
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["roi"] == report["roi"]
    for name in ("normals.png", "curvature.png", "integrability.png", "residual.png", "height.png"):
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[:2] == (report["roi"]["h"], report["roi"]["w"])
    assert len(report["files"]["registered"]) == 4
    if report["files"]["mesh"] is None:  # the exporter is another module of the project
        assert any("mesh not written" in n for n in report["notes"])
    else:
        assert (out / report["files"]["mesh"]).read_bytes()[:3] == b"ply"
    arrays = np.load(out / "flatbed.npz")
    roi = report["roi"]
    truth = sim.normals[roi["y"] : roi["y"] + roi["h"], roi["x"] : roi["x"] + roi["w"]]
    coin = sim.object_mask[roi["y"] : roi["y"] + roi["h"], roi["x"] : roi["x"] + roi["w"]]
    dot = np.clip(np.sum(arrays["normals"] * truth, axis=-1), -1, 1)
    err = np.degrees(np.arccos(dot))[coin & arrays["mask"]]
    assert np.nanmean(err) < 2.0
    # the normal map PNG encodes x, y in [-1, 1] and z in [0, 1]
    rgb = cv2.imread(str(out / "normals.png"))[..., ::-1].astype(float)
    n = arrays["normals"]
    ok = np.all(np.isfinite(n), axis=-1)
    np.testing.assert_allclose(rgb[ok][:, 2], np.clip(n[ok][:, 2], 0, 1) * 255, atol=0.51)


def test_flatbed_command_notes_a_wrong_lamp_azimuth(scan_files, tmp_path, capsys):
    _, paths = scan_files
    argv = ["flatbed", *paths, "--alpha", "40", "--light-azimuth", "0", "--no-height"]
    assert main([*argv, "--out", str(tmp_path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert not report["light_azimuth_check"]["agrees"]
    assert abs(report["light_azimuth_check"]["estimated_mod_180_deg"] - 90.0) < 5.0
    assert any("--light-azimuth" in note for note in report["notes"])


def test_flatbed_command_usage_errors(scan_files, tmp_path, capsys):
    _, paths = scan_files
    assert main(["flatbed", *paths, "--out", str(tmp_path), "--board", "nine"]) == 2
    assert "--board must be COLUMNSxROWS" in capsys.readouterr().err
    assert main(["flatbed", *paths, "--out", str(tmp_path), "--roi", "1,2"]) == 2
    with pytest.raises(SystemExit) as exc:
        main(["flatbed", *paths, "--out", str(tmp_path), "--alpha", "95"])
    assert exc.value.code == 2
    assert "argument --alpha: must be in (0, 90); got 95" in capsys.readouterr().err
    missing = [*paths[:3], str(tmp_path / "nope.png")]
    assert main(["flatbed", *missing, "--out", str(tmp_path)]) == 1
    assert "scan not found" in capsys.readouterr().err
    assert main(["flatbed", *paths, "--out", str(tmp_path), "--board", "7x7"]) == 1
    assert "no checkerboard with 7x7 inner corners" in capsys.readouterr().err


def test_bench_flatbed_json_and_written_scans(tmp_path, capsys):
    folder = tmp_path / "sim"
    argv = ["bench", "flatbed", "--size", "320", "320", "--large-megapixels", "0"]
    argv += ["--repeats", "1", "--seed", "4", "--write-scans", str(folder), "--json"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["size"] == [320, 320]
    assert result["registration_error_px"] <= 0.1
    assert result["angular_error_deg"]["mean"] <= 2.0
    assert set(result["time_s"]) == {"register", "normals", "curvature"}
    assert result["environment"]["blas_threads"] == 1
    truth = json.loads((folder / "truth.json").read_text())
    assert len(truth["scans"]) == 4 and all((folder / s).is_file() for s in truth["scans"])
    assert "facebooth flatbed" in truth["command"]


def test_signed_colours():
    rgb = signed_to_rgb(np.array([[1.0, -1.0, 0.0, np.nan, 0.5]]), scale=1.0)
    assert tuple(rgb[0, 0]) == (255, 0, 0)  # positive: red
    assert tuple(rgb[0, 1]) == (0, 0, 255)  # negative: blue
    assert tuple(rgb[0, 2]) == (255, 255, 255)  # zero: white
    assert tuple(rgb[0, 3]) == (0, 0, 0)  # no value: black
    assert rgb[0, 4, 0] == 255 and 100 < rgb[0, 4, 1] < 160  # half saturated red
