import json

import cv2
import numpy as np
import pytest

from capture import SyntheticBooth, default_rig, save_frameset
from facebooth._calibration_io import load_calibration
from facebooth._cli import main


@pytest.fixture(scope="module")
def sphere_sets(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    booth = SyntheticBooth(seed=0, rig=default_rig())
    sphere, truth = booth.render_sphere()
    save_frameset(sphere, root / "sphere")
    # a second, smaller sphere to reconstruct (same rig, same lights)
    small, small_truth = booth.render_sphere(radius_m=0.045)
    save_frameset(small, root / "small")
    other = small.replace(
        frames=small.frames[:3],
        light_ids=small.light_ids[:3],
        light_positions=small.light_positions[:3],
        timestamps=None,
    )
    save_frameset(other, root / "three")
    return root, truth, small_truth


def test_calibrate_then_reconstruct(sphere_sets, capsys):
    root, truth, small_truth = sphere_sets
    cal_dir = root / "cal"
    code = main(
        [
            "calibrate",
            str(root / "sphere"),
            "--rig",
            "photoface-default",
            "--out",
            str(cal_dir),
            "--table-size",
            "4000",
            "--json",
        ]
    )
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["sphere"]["center"][0] - truth.extra["centre_px"][0]) < 0.5
    assert abs(out["sphere"]["radius_px"] - truth.extra["radius_px"]) < 1.0
    assert set(out["residuals"]) == {"L1", "L2", "L3", "L4"}
    assert (cal_dir / "virtual" / "L1_real_virtual.png").exists()
    cal = load_calibration(cal_dir)
    assert cal.table_normals.shape == (4000, 3) and cal.rig == "photoface-default"

    rec = root / "rec"
    code = main(
        [
            "reconstruct",
            str(root / "small"),
            "--calibration",
            str(cal_dir),
            "--out",
            str(rec),
            "--json",
        ]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["quality"]["valid_pixels"] > 0 and report["timings_s"]["ebps"] > 0
    with np.load(rec / "normals.npz") as z:
        normals = z["normals"]
        assert z["albedo"].shape == normals.shape[:2]
    gt = small_truth.normals
    both = np.all(np.isfinite(gt), axis=2) & np.all(np.isfinite(normals), axis=2)
    both &= gt[..., 2] > 0.5
    err = np.degrees(np.arccos(np.clip(np.sum(normals[both] * gt[both], axis=1), -1, 1)))
    assert np.median(err) < 3.0
    png = cv2.imread(str(rec / "normals.png"))[:, :, ::-1]
    r, c = np.argwhere(both)[0]
    expect = np.round((np.clip(normals[r, c, :2], -1, 1) + 1) * 127.5)
    assert np.abs(png[r, c, :2].astype(int) - expect).max() <= 1
    for name in ("albedo.png", "residual.png", "report.json"):
        assert (rec / name).exists()


def test_mismatched_frames_and_calibration_fail_clearly(sphere_sets, capsys):
    root, _, _ = sphere_sets
    cal_dir = root / "cal2"
    assert (
        main(
            [
                "calibrate",
                str(root / "sphere"),
                "--rig",
                "photoface-default",
                "--out",
                str(cal_dir),
                "--table-size",
                "1000",
            ]
        )
        == 0
    )
    capsys.readouterr()
    code = main(
        [
            "reconstruct",
            str(root / "three"),
            "--calibration",
            str(cal_dir),
            "--out",
            str(root / "bad"),
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert "frames have 3 lights but the calibration was made for 4" in err
    code = main(
        [
            "reconstruct",
            str(root / "small"),
            "--calibration",
            str(root / "nope"),
            "--out",
            str(root / "bad"),
        ]
    )
    assert code == 1 and "no calibration at" in capsys.readouterr().err
    with pytest.raises(ValueError, match="frames come from rig 'other-rig'"):
        load_calibration(cal_dir, rig="other-rig")
    assert (
        main(
            [
                "calibrate",
                str(root / "sphere"),
                "--rig",
                "photoface-default",
                "--out",
                str(root / "c3"),
                "--degree",
                "0",
            ]
        )
        == 2
    )
