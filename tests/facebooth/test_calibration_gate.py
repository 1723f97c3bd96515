"""The calibration is checked before it is stored: a good sphere passes, a face, a dead
light and a non-sphere are refused naming the failed check; the CLI exits 1 and writes
nothing."""

import json

import numpy as np
import pytest
from scipy import ndimage

from capture import SyntheticBooth, default_rig, save_frameset
from facebooth.booth._calibrate import (
    FIT_RESIDUAL_LIMIT,
    HALF_SPHERE_LIMIT_DEG,
    LIGHT_LEVEL_LIMIT,
    OUTLINE_LIMIT,
    VIRTUAL_LIMIT,
    CalibrationRefused,
    calibrate_rig,
    calibration_failures,
)
from facebooth.cli._main import main
from reconstruct import CalibrationFigures


@pytest.fixture(scope="module")
def booth():
    return SyntheticBooth(seed=21, rig=default_rig())


@pytest.fixture(scope="module")
def sphere(booth):
    return booth.render_sphere()[0]


@pytest.fixture(scope="module")
def face(booth):
    return booth.render_walker(1, 0)[0]


def test_the_synthetic_sphere_passes_and_keeps_its_figures(booth, sphere):
    cal, outline, _ = calibrate_rig(sphere, booth.rig, table_size=2000)
    checks = cal.meta["checks"]
    f, limits = checks["figures"], checks["limits"]
    assert f["outline_rms_px"] == pytest.approx(outline.rms)
    assert f["outline_rms_relative"] <= limits["outline_rms_relative"]
    assert set(f["fit_residual_relative"]) == set(sphere.light_ids)
    assert max(f["virtual_rms_relative"].values()) <= limits["virtual_rms_relative"]
    assert f["half_sphere_deg"] <= limits["half_sphere_deg"]
    assert f["half_sphere_pixels"] > 1000


def _refused(frameset, rig):
    with pytest.raises(CalibrationRefused) as info:
        calibrate_rig(frameset, rig, table_size=2000)
    return info.value


def test_a_face_is_refused_by_its_outline(booth, face):
    from capture._ambient import subtract_ambient
    from reconstruct import find_sphere

    exc = _refused(face, booth.rig)
    assert exc.check == "sphere outline" and exc.figures is None
    assert str(exc).startswith("calibration refused: sphere outline residual")
    outline = find_sphere(subtract_ambient(face)[0].frames)
    assert outline.rms / outline.radius > OUTLINE_LIMIT
    assert f"residual {outline.rms:.2f} px" in str(exc)


def test_a_dead_light_is_refused_by_its_level(booth, sphere):
    frames = sphere.frames.copy()
    frames[2] = sphere.dark  # L3 did not fire: its frame is the dark frame
    exc = _refused(sphere.replace(frames=frames), booth.rig)
    assert exc.check == "light level"
    assert "light L3" in str(exc)
    assert exc.figures.light_level[2] < LIGHT_LEVEL_LIMIT


def test_a_non_sphere_is_refused_by_its_outline(booth, sphere):
    # the sphere stretched by 15 % across: an ellipse shaded like the sphere
    frames = ndimage.zoom(sphere.frames, (1, 1, 1.15), order=1)
    c0 = (frames.shape[2] - sphere.frames.shape[2]) // 2
    frames = frames[:, :, c0 : c0 + sphere.frames.shape[2]].astype(sphere.frames.dtype)
    exc = _refused(sphere.replace(frames=frames), booth.rig)
    assert exc.check == "sphere outline"


def _figures(**bad):
    good = dict(
        outline_rms_px=0.2,
        radius_px=80.0,
        in_frame=True,
        light_level=np.ones(4),
        fit_residual=np.full(4, 0.01),
        virtual_rms=np.full(4, 0.015),
        half_sphere_deg=1.0,
        half_sphere_median_deg=0.9,
        half_sphere_pixels=5000,
        half_sphere_coverage=1.0,
    )
    return CalibrationFigures(**{**good, **bad})


@pytest.mark.parametrize(
    "bad, check",
    [
        ({"in_frame": False}, "sphere outline"),
        ({"fit_residual": np.array([0.01, 2 * FIT_RESIDUAL_LIMIT, 0.01, 0.01])}, "shading fit"),
        ({"virtual_rms": np.array([0.01, 0.01, 0.01, 2 * VIRTUAL_LIMIT])}, "virtual sphere"),
        ({"virtual_rms": np.array([0.01, np.nan, 0.01, 0.01])}, "virtual sphere"),
        ({"half_sphere_deg": 2 * HALF_SPHERE_LIMIT_DEG}, "half-sphere self-test"),
        ({"half_sphere_deg": float("nan")}, "half-sphere self-test"),
    ],
)
def test_each_check_names_itself(bad, check):
    failures = calibration_failures(_figures(**bad), ["L1", "L2", "L3", "L4"])
    assert [c for c, _ in failures] == [check]
    assert calibration_failures(_figures(), ["L1", "L2", "L3", "L4"]) == []


def test_the_worst_light_is_named():
    fit = np.array([0.01, 1.5 * FIT_RESIDUAL_LIMIT, 3 * FIT_RESIDUAL_LIMIT, 0.01])
    (failure,) = calibration_failures(_figures(fit_residual=fit), ["a", "b", "c", "d"])
    assert "light c" in failure[1]


def test_cli_calibrate_on_a_face_exits_1_and_writes_nothing(face, tmp_path, capsys):
    save_frameset(face, tmp_path / "face")
    out, db = tmp_path / "cal", tmp_path / "g.sqlite"
    code = main(
        ["calibrate", str(tmp_path / "face"), "--rig", "photoface-default", "--out", str(out),
         "--store", "--db", f"sqlite:///{db}", "--table-size", "2000"]
    )  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1
    assert err[0].startswith("facebooth calibrate: error: calibration refused: sphere outline")
    assert "% of the radius)" in err[0]
    assert not out.exists() and not db.exists()


def test_cli_calibrate_prints_and_stores_the_figures(booth, sphere, tmp_path, capsys):
    save_frameset(sphere, tmp_path / "sphere")
    code = main(
        ["calibrate", str(tmp_path / "sphere"), "--rig", "photoface-default", "--out",
         str(tmp_path / "cal"), "--table-size", "2000", "--json"]
    )  # fmt: skip
    assert code == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["checks"]["figures"]["half_sphere_deg"] <= HALF_SPHERE_LIMIT_DEG
    from facebooth.booth._calibration_io import load_calibration

    assert load_calibration(tmp_path / "cal").meta["checks"] == payload["checks"]
