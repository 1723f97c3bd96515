import json

import cv2
import numpy as np
import pytest

from capture import SyntheticBooth, default_rig, save_frameset
from facebooth.booth._calibration_io import load_calibration
from facebooth.cli._main import main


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


@pytest.fixture(scope="module")
def walker_truth(sphere_sets):
    """A moving synthetic walker of the same booth, saved with and without its dark frame."""
    root = sphere_sets[0]
    booth = SyntheticBooth(seed=0, rig=default_rig())
    walker, truth = booth.render_walker(0, 0)
    save_frameset(walker, root / "walker")
    save_frameset(walker.replace(dark=None), root / "walker_nodark")
    return truth


def calibrate_sphere(root, cal_dir, table_size, *options):
    """``facebooth calibrate`` on the reference sphere; its exit code."""
    return main(
        ["calibrate", str(root / "sphere"), "--rig", "photoface-default", "--out", str(cal_dir),
         "--table-size", str(table_size), *options]
    )  # fmt: skip


def test_calibrate(sphere_sets, capsys):
    root, truth, small_truth = sphere_sets
    cal_dir = root / "cal"
    assert calibrate_sphere(root, cal_dir, 4000, "--json") == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["sphere"]["center"][0] - truth.extra["centre_px"][0]) < 0.5
    assert abs(out["sphere"]["radius_px"] - truth.extra["radius_px"]) < 1.0
    assert set(out["residuals"]) == {"L1", "L2", "L3", "L4"}
    assert (cal_dir / "virtual" / "L1_real_virtual.png").exists()
    cal = load_calibration(cal_dir)
    assert cal.table_normals.shape == (4000, 3) and cal.rig == "photoface-default"


STAGES = ("register", "ambient", "crop", "normals", "mask", "integrate")
OUTPUTS = (
    "normals.npz",
    "normals.png",
    "albedo.png",
    "residual.png",
    "weight_mask.png",
    "height.npz",
    "height_16bit.png",
    "height_false_colour.png",
    "height_relief.png",
    "mesh.ply",
    "mesh.obj",
    "overview.png",
    "report.json",
)


def test_reconstruct_walker_runs_the_whole_pipeline(sphere_sets, walker_truth, capsys):
    from facebooth.booth._pipeline import uncrop
    from reconstruct import angular_error_stats, height_error_stats

    root, _, _ = sphere_sets
    cal_dir = root / "cal_walker"
    assert calibrate_sphere(root, cal_dir, 3000) == 0
    capsys.readouterr()
    rec = root / "rec"
    code = main(
        ["reconstruct", str(root / "walker"), "--calibration", str(cal_dir), "--out", str(rec),
         "--json"]
    )  # fmt: skip
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    for name in OUTPUTS:
        assert (rec / name).stat().st_size > 0, name
    assert set(STAGES) <= set(report["timings_s"])
    assert all(report["timings_s"][s] > 0 for s in STAGES)
    assert report["crop"]["method"] in ("haar", "bright") and len(report["crop"]["box"]) == 4
    assert 0.1 < report["mask_fraction"] < 0.9
    assert report["registration"]["method"] and len(report["registration"]["shift_px"]) == 4
    truth = walker_truth
    assert abs(report["scale"]["mm_per_pixel"] / truth.mm_per_pixel - 1) < 0.1
    with np.load(rec / "normals.npz") as z:
        box, shape = z["crop_box"], truth.normals.shape[:2]
        normals = uncrop(z["normals"], box, shape)
        height = uncrop(z["height_mm"], box, shape)
        mask = uncrop(z["mask"], box, shape)
        assert z["height_mm"].shape == z["albedo"].shape == z["mask"].shape
        assert np.isnan(z["height_mm"][~z["mask"]]).all()
    # the mask keeps most of the face and lets in little else
    region = mask & truth.face_mask
    assert region.sum() > 0.6 * truth.face_mask.sum()
    assert (mask & ~truth.object_mask).sum() < 0.02 * mask.sum()
    assert angular_error_stats(normals, truth.normals, region)["median_deg"] < 6.0
    assert height_error_stats(height, truth.height_mm, region)["rmse"] < 6.0
    png = cv2.imread(str(rec / "normals.png"))[:, :, ::-1]
    r, c = np.argwhere(region)[0]
    x0, y0 = box[:2]
    expect = np.round((np.clip(normals[r, c, :2], -1, 1) + 1) * 127.5)
    assert np.abs(png[r - y0, c - x0, :2].astype(int) - expect).max() <= 1
    ply = (rec / "mesh.ply").read_bytes()
    assert b"element vertex " in ply and b"property uchar red" in ply
    n_vertices = int(ply.split(b"element vertex ")[1].split(b"\n")[0])
    assert n_vertices == int(np.isfinite(z_height(rec)).sum())
    obj = (rec / "mesh.obj").read_text().splitlines()
    assert sum(line.startswith("vn ") for line in obj) == n_vertices

    # a refused capture: without its dark frame the ambient light cannot be removed
    code = main(
        ["reconstruct", str(root / "walker_nodark"), "--calibration", str(cal_dir),
         "--out", str(root / "rec_bad"), "--no-register"]
    )  # fmt: skip
    assert code == 1
    err = capsys.readouterr().err.strip()
    assert "capture rejected at the ambient stage" in err and "\n" not in err


def z_height(rec):
    with np.load(rec / "height.npz") as z:
        return z["height_mm"]


def test_mismatched_frames_and_calibration_fail_clearly(sphere_sets, capsys):
    root, _, _ = sphere_sets
    cal_dir = root / "cal2"
    assert calibrate_sphere(root, cal_dir, 1000) == 0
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
    calibrate = ["calibrate", str(root / "sphere"), "--rig", "photoface-default"]
    with pytest.raises(SystemExit) as exc:
        main([*calibrate, "--out", str(root / "c3"), "--degree", "0"])
    assert exc.value.code == 2
