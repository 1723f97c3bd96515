"""The booth's pipeline on a synthetic walker: photometric distance and perspective heights."""

import numpy as np
import pytest

from capture import SyntheticBooth, default_rig
from capture._ambient import subtract_ambient
from facebooth.booth._calibrate import calibrate_rig
from facebooth.booth._pipeline import uncrop
from facebooth.booth._walker import PipelineOptions, StageTimer, reconstruct_walker
from reconstruct import (
    BoothNormalsError,
    NearLights,
    booth_normals,
    ebps_normals,
    height_error_stats,
)


@pytest.fixture(scope="module")
def walker():
    booth = SyntheticBooth(seed=3, rig=default_rig())
    sphere, _ = booth.render_sphere()
    cal, _, _ = calibrate_rig(sphere, booth.rig, table_size=4000)
    fs, truth = booth.render_walker(2, 1)
    return booth.rig, cal, fs, truth


def _height_rmse(recon, details, truth):
    box, size = details.crop.box, truth.height_mm.shape
    mask = uncrop(recon.mask, box, size, fill=False) & truth.face_mask
    return height_error_stats(uncrop(recon.height, box, size), truth.height_mm, mask)["rmse"]


def test_distance_comes_from_the_shading(walker):
    rig, cal, fs, truth = walker
    recon, details = reconstruct_walker(fs, cal, rig)
    box, size = details.crop.box, truth.depth_m.shape
    mask = uncrop(recon.mask, box, size, fill=False) & np.isfinite(truth.depth_m)
    true_depth = float(np.exp(np.mean(np.log(truth.depth_m[mask]))))
    assert details.scale.source == "photometric"
    assert details.scale.projection == "perspective"
    assert abs(details.scale.distance_m / true_depth - 1) < 0.05
    assert details.distance.face_width_m > 0 and not details.distance.at_bound
    assert recon.mm_per_pixel == pytest.approx(1000 * details.scale.distance_m / rig.focal_px)
    assert _height_rmse(recon, details, truth) < 2.5


def test_given_scale_is_kept_and_orthographic_still_runs(walker):
    rig, cal, fs, truth = walker
    recon, details = reconstruct_walker(
        fs, cal, rig, PipelineOptions(projection="orthographic"), mm_per_pixel=truth.mm_per_pixel
    )
    assert details.scale.source == "given"
    assert details.distance.photometric_m is None
    assert recon.mm_per_pixel == pytest.approx(truth.mm_per_pixel)
    assert _height_rmse(recon, details, truth) < 6.0


def test_details_are_typed_and_their_dict_has_the_reported_keys(walker):
    rig, cal, fs, truth = walker
    recon, details = reconstruct_walker(fs, cal, rig, mm_per_pixel=truth.mm_per_pixel)
    plain = details.to_dict()
    assert list(plain) == ["registration", "crop", "distance", "scale", "frames"]
    assert plain["scale"] == {
        "mm_per_pixel": details.scale.mm_per_pixel,
        "distance_m": details.scale.distance_m,
        "source": "given",
        "projection": "perspective",
    }
    assert plain["crop"] == details.crop.to_dict()
    reg = plain["registration"]
    assert reg["method"] == details.registration.method
    assert len(reg["shift_px"]) == len(details.registration.warps)
    assert plain["frames"] is details.frames
    _, still = reconstruct_walker(fs, cal, rig, PipelineOptions(register=False))
    assert still.registration is None and still.to_dict()["registration"] is None
    assert set(still.to_dict()["distance"]) == {
        "photometric_m",
        "at_bound",
        "pixels",
        "face_width_m",
    }


def test_stage_timer_records_each_stage_once_in_order():
    timer = StageTimer()
    with timer.stage("first"):
        pass
    with timer.stage("second"):
        pass
    with pytest.raises(RuntimeError):
        with timer.stage("failed"):
            raise RuntimeError("boom")
    assert list(timer.seconds) == ["first", "second"]  # a stage that raised is not timed


def test_unknown_projection_is_refused():
    with pytest.raises(ValueError, match="projection must be one of perspective, orthographic"):
        PipelineOptions(projection="fisheye")


def _angles(a, b):
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


def test_booth_normals_find_the_face_and_its_distance(walker):
    rig, cal, _, _ = walker
    fs, truth = SyntheticBooth(seed=3, rig=rig).render_walker(2, 1, motion=False)
    frames = subtract_ambient(fs)[0].frames
    lights = NearLights.from_calibration(
        cal,
        rig.light_positions,
        sphere_radius_m=cal.meta["sphere_radius_m"],
        focal=rig.focal_px,
        principal_point=rig.principal_point,
    )
    stage = booth_normals(frames, cal, lights, initial_distance_m=rig.subject_distance_m)
    face = truth.face_mask
    true_depth = float(np.exp(np.mean(np.log(truth.depth_m[face]))))
    assert abs(stage.distance_m / true_depth - 1) < 0.03
    assert not stage.estimate.at_bound
    # the corrected region holds the face and not much more
    assert stage.near_region[face].mean() > 0.95
    assert stage.near_region.sum() < 2.0 * face.sum()
    far = ebps_normals(frames, cal)
    ok = face & stage.result.valid & far.valid
    e_stage = _angles(stage.result.normals[ok], truth.normals[ok]).mean()
    e_far = _angles(far.normals[ok], truth.normals[ok]).mean()
    assert e_stage < 0.8 * e_far
    # outside the corrected region it is the far-light look-up at the same threshold
    same = ebps_normals(frames, cal, dark_threshold=stage.result.dark_threshold)
    out = ~stage.near_region & same.valid
    np.testing.assert_array_equal(stage.result.normals[out], same.normals[out])
    # a known distance is used as given
    given = booth_normals(frames, cal, lights, distance_m=1.9)
    assert given.distance_m == 1.9 and given.estimate is None


def test_booth_normals_refuse_a_frame_without_a_face(walker):
    rig, cal, fs, _ = walker
    frames = np.zeros((4, 120, 160))
    lights = NearLights.from_calibration(
        cal, rig.light_positions, sphere_radius_m=0.06, focal=rig.focal_px,
        principal_point=rig.principal_point,
    )  # fmt: skip
    with pytest.raises(BoothNormalsError, match="no reliable face pixels") as exc:
        booth_normals(frames, cal, lights)
    assert exc.value.step == "mask"
