"""The booth's pipeline on a synthetic walker: photometric distance and perspective heights."""

import numpy as np
import pytest

from capture import SyntheticBooth, default_rig
from facebooth._calibrate import calibrate_rig
from facebooth._pipeline import uncrop
from facebooth._walker import PipelineOptions, reconstruct_walker
from reconstruct import height_error_stats


@pytest.fixture(scope="module")
def walker():
    booth = SyntheticBooth(seed=3, rig=default_rig())
    sphere, _ = booth.render_sphere()
    cal, _, _ = calibrate_rig(sphere, booth.rig, table_size=4000)
    fs, truth = booth.render_walker(2, 1)
    return booth.rig, cal, fs, truth


def _height_rmse(recon, details, truth):
    box, size = details["crop"]["box"], truth.height_mm.shape
    mask = uncrop(recon.mask, box, size, fill=False) & truth.face_mask
    return height_error_stats(uncrop(recon.height, box, size), truth.height_mm, mask)["rmse"]


def test_distance_comes_from_the_shading(walker):
    rig, cal, fs, truth = walker
    recon, details = reconstruct_walker(fs, cal, rig)
    box, size = details["crop"]["box"], truth.depth_m.shape
    mask = uncrop(recon.mask, box, size, fill=False) & np.isfinite(truth.depth_m)
    true_depth = float(np.exp(np.mean(np.log(truth.depth_m[mask]))))
    assert details["scale"]["source"] == "photometric"
    assert details["scale"]["projection"] == "perspective"
    assert abs(details["scale"]["distance_m"] / true_depth - 1) < 0.05
    assert details["distance"]["face_width_m"] > 0 and not details["distance"]["at_bound"]
    assert recon.mm_per_pixel == pytest.approx(1000 * details["scale"]["distance_m"] / rig.focal_px)
    assert _height_rmse(recon, details, truth) < 2.5


def test_given_scale_is_kept_and_orthographic_still_runs(walker):
    rig, cal, fs, truth = walker
    recon, details = reconstruct_walker(
        fs, cal, rig, PipelineOptions(projection="orthographic"), mm_per_pixel=truth.mm_per_pixel
    )
    assert details["scale"]["source"] == "given"
    assert "photometric_m" not in details["distance"]
    assert recon.mm_per_pixel == pytest.approx(truth.mm_per_pixel)
    assert _height_rmse(recon, details, truth) < 6.0


def test_unknown_projection_is_refused():
    with pytest.raises(ValueError, match="projection must be one of perspective, orthographic"):
        PipelineOptions(projection="fisheye")
