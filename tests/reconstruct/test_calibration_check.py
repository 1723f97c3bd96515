"""Calibration check figures on analytic spheres: small for a sphere, large where it is not."""

import numpy as np
import pytest

from reconstruct import calibrate_sphere, calibration_figures, checkerboard, find_sphere
from tests.reconstruct._spheres import render_sphere


def _figures(frames, **kw):
    outline = find_sphere(frames)
    cal = calibrate_sphere(
        frames, center=outline.center, radius=outline.radius, table_size=2000, **kw
    )
    return calibration_figures(frames, cal, outline.rms, table_size=2000), outline


@pytest.fixture(scope="module")
def lambert():
    rng = np.random.default_rng(3)
    frames, _, _ = render_sphere()
    return frames + rng.normal(0, 0.002, frames.shape)


def test_checkerboard_colours_alternate_by_block():
    board = checkerboard((4, 6), 2)
    assert board[0, 0] and board[1, 1] and not board[0, 2] and not board[2, 0]
    assert board[2, 2] and board.sum() == 12
    with pytest.raises(ValueError, match="block must be an integer >= 1; got 0"):
        checkerboard((4, 4), 0)


def test_a_lambertian_sphere_has_small_figures(lambert):
    f, outline = _figures(lambert)
    assert f.radius_px == pytest.approx(72.0, abs=0.5)
    assert f.in_frame
    assert f.outline_rms_relative < 0.005
    np.testing.assert_allclose(f.light_level, 1.0, atol=0.05)  # four equal lights
    assert np.all(f.fit_residual < 0.02) and np.all(f.virtual_rms < 0.03)
    # the held-out colour's normals come back to about a degree
    # (pixels lit by fewer than three lights near the rim get none)
    assert f.half_sphere_deg < 1.5 and f.half_sphere_coverage > 0.9
    d = f.to_dict(["a", "b", "c", "d"])
    assert set(d["fit_residual_relative"]) == {"a", "b", "c", "d"}


def test_a_dead_light_shows_in_its_level(lambert):
    frames = lambert.copy()
    frames[2] = np.random.default_rng(4).normal(0, 0.002, frames[2].shape)
    f, _ = _figures(frames)
    assert np.argmin(f.light_level) == 2 and f.light_level[2] < 0.05
    assert np.all(np.delete(f.light_level, 2) > 0.9)


def test_an_ellipse_is_no_circle_and_a_moved_frame_breaks_the_model(lambert):
    from scipy import ndimage

    stretched = ndimage.zoom(lambert, (1, 1, 1.2), order=1)
    c0 = (stretched.shape[2] - lambert.shape[2]) // 2
    f, _ = _figures(stretched[:, :, c0 : c0 + lambert.shape[2]])
    good, _ = _figures(lambert)
    assert f.outline_rms_relative > 5 * good.outline_rms_relative
    moved = lambert.copy()
    moved[1] = ndimage.shift(moved[1], (0, 10), order=1)
    g, _ = _figures(moved)
    assert g.virtual_rms[1] > 2 * good.virtual_rms[1]
    assert g.half_sphere_deg > good.half_sphere_deg


def test_a_circle_past_the_frame_is_not_in_it(lambert):
    frames, _, _ = render_sphere(center=(20.0, 80.0))
    outline = find_sphere(frames)
    cal = calibrate_sphere(frames, center=outline.center, radius=outline.radius, table_size=500)
    f = calibration_figures(frames, cal, outline.rms, table_size=500)
    assert not f.in_frame
