"""The weight mask of Saracchini et al. 2013 (section 6.1)."""

import numpy as np
import pytest

from capture import SyntheticBooth
from capture._synth import REGION_BACKGROUND, REGION_CLOTHES, REGION_HAIR, REGION_SKIN
from reconstruct import calibrate_sphere, ebps_normals, weight_mask


def _flat(h=40, w=50, value=0.5, n=4):
    frames = np.full((n, h, w), value, dtype=np.float32)
    normals = np.zeros((h, w, 3), dtype=np.float32)
    normals[..., 2] = 1.0
    residual = np.zeros((h, w), dtype=np.float32)
    return frames, normals, residual


def test_weight_formula_before_morphology():
    frames, normals, residual = _flat()
    residual[:, 25:] = 0.02  # delta = 0.02 * ||S|| / sigma = 0.02 * 1.0 / 0.02 = 1
    wm = weight_mask(
        frames, normals, residual, sigma=0.02, open_size=0, close_size=0, min_weight=0.0
    )
    s2 = 4 * 0.5**2
    np.testing.assert_allclose(wm.raw_weight[:, :25], s2, rtol=1e-6)
    np.testing.assert_allclose(wm.raw_weight[:, 25:], s2 * np.exp(-0.5), rtol=1e-6)
    np.testing.assert_allclose(wm.weight[:, 25:], np.exp(-0.5), rtol=1e-5)


def test_grazing_dark_and_badly_matched_pixels_are_dropped():
    frames, normals, residual = _flat()
    normals[:5] = [0.0, 0.9995, 0.0316 * 0.5]  # n_z below epsilon_1 = 0.03
    frames[:, 35:] = 0.1  # weight (0.1/0.5)^2 = 0.04 < epsilon_2 after normalisation
    residual[10:20, :10] = 0.2  # delta = 10: exp(-50) ~ 0
    wm = weight_mask(frames, normals, residual, open_size=0, close_size=0)
    assert not wm.mask[:5].any()
    assert not wm.mask[35:].any()
    assert not wm.mask[10:20, :10].any()
    assert wm.mask[20:30, 10:40].all()


def test_saturated_pixels_get_no_weight():
    frames, normals, residual = _flat()
    frames[2, 10:12, 20:23] = np.nan  # saturated in one frame, the normal still given
    wm = weight_mask(frames, normals, residual, open_size=0, close_size=0)
    assert not wm.mask[10:12, 20:23].any()
    assert np.all(wm.raw_weight[10:12, 20:23] == 0)
    assert wm.mask.sum() == frames[0].size - 6


def test_percentile_scale_is_numpys():
    from reconstruct._mask import _percentile

    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 1000):
        v = rng.random(n)
        for q in (0.0, 50.0, 95.0, 100.0):
            assert _percentile(v.copy(), q) == pytest.approx(np.percentile(v, q), rel=1e-12)


def test_keeps_the_most_central_component_and_fills_small_holes():
    frames, normals, residual = _flat(60, 60)
    normals[:, 28:32] = np.nan  # split the image into a left and a right part
    residual[:, 28:32] = np.nan
    residual[:, :28] = 1.0  # the left part is badly matched: nothing there
    residual[:, 32:] = 0.0
    normals[40:42, 45:47] = np.nan  # a 2x2 hole in the right part (a nostril)
    residual[40:42, 45:47] = np.nan
    wm = weight_mask(frames, normals, residual, centre=(50, 30))
    assert not wm.mask[:, :30].any()
    assert wm.mask[40:42, 45:47].all()  # closed
    right_only = weight_mask(frames, normals, residual * 0.0, centre=(55, 30))
    assert right_only.mask[:, 40].all() and not right_only.mask[:, 10].any()


def test_option_checks():
    frames, normals, residual = _flat()
    with pytest.raises(ValueError, match="sigma must be a positive number"):
        weight_mask(frames, normals, residual, sigma=0)
    with pytest.raises(ValueError, match=r"min_weight must lie in \[0, 1\]"):
        weight_mask(frames, normals, residual, min_weight=2)
    with pytest.raises(ValueError, match="open_size must be a non-negative integer"):
        weight_mask(frames, normals, residual, open_size=2.5)
    with pytest.raises(ValueError, match="must have the same shape"):
        weight_mask(frames, normals[:-1], residual)


@pytest.fixture(scope="module")
def booth_and_calibration():
    booth = SyntheticBooth(seed=0)
    sphere, _ = booth.render_sphere()
    cal = calibrate_sphere(
        np.clip(sphere.frames - sphere.dark, 0, None), rig=sphere.rig, light_ids=sphere.light_ids
    )
    return booth, cal


@pytest.fixture(scope="module")
def walker_reconstruction(booth_and_calibration):
    booth, cal = booth_and_calibration
    fs, truth = booth.render_walker(1, 0, motion=False)
    frames = np.clip(fs.frames - fs.dark, 0, None)
    return frames, ebps_normals(frames, cal), truth


def test_mask_keeps_the_face_and_excludes_background_hair_and_clothes(walker_reconstruction):
    frames, res, truth = walker_reconstruction
    wm = weight_mask(frames, res.normals, res.residual)
    skin = truth.regions == REGION_SKIN
    kept = (wm.mask & skin).sum() / skin.sum()
    assert kept > 0.75
    assert (wm.mask & (truth.regions == REGION_BACKGROUND)).sum() == 0
    assert (wm.mask & (truth.regions == REGION_CLOTHES)).sum() == 0
    hair = truth.regions == REGION_HAIR
    assert (wm.mask & hair).sum() < 0.1 * hair.sum()
    assert (wm.mask & ~truth.face_mask).sum() < 0.1 * wm.mask.sum()


def test_dark_skin_keeps_its_mask(walker_reconstruction, booth_and_calibration):
    # Halving the skin's brightness (a darker skin tone; eyes, hair and clothes unchanged)
    # must not cut the face out: with the brightest few per cent setting the scale and a
    # quadratic brightness term, a 99th-percentile normalisation kept about a third.
    frames, _, truth = walker_reconstruction
    skin = truth.regions == REGION_SKIN
    darker = frames.copy()
    darker[:, skin] *= 0.5
    _, cal = booth_and_calibration
    res = ebps_normals(darker, cal)
    wm = weight_mask(darker, res.normals, res.residual)
    assert (wm.mask & skin).sum() > 0.75 * skin.sum()
    assert (wm.mask & ~truth.face_mask).sum() < 0.1 * wm.mask.sum()


def test_the_face_is_the_largest_component_near_the_centre():
    # a small blob on the centre (the tip of a nose cut off by its shadows) and the
    # face's large region beside it: the face wins; a far larger region away does not
    w = np.zeros((200, 200), np.float32)
    w[95:106, 95:106] = 1.0
    w[60:160, 115:190] = 1.0
    w[:40, :200] = 1.0
    res = np.zeros((200, 200))
    normals = np.zeros((200, 200, 3))
    normals[..., 2] = 1.0
    frames = np.stack([w, w, w])
    wm = weight_mask(frames, normals, res, open_size=0, close_size=0)
    assert wm.mask[100, 150] and not wm.mask[100, 100] and not wm.mask[10, 10]


def test_without_a_central_component_the_nearest_is_kept():
    frames, normals, residual = _flat(80, 80)
    residual[:] = 1.0  # nothing matches ...
    residual[2:12, 2:12] = 0.0  # ... but two corner patches, the nearer one is kept
    residual[70:78, 60:78] = 0.0
    wm = weight_mask(frames, normals, residual, centre=(40, 40), open_size=0, close_size=0)
    assert wm.mask[72, 70] and not wm.mask[5, 5]
    assert wm.mask.sum() == 8 * 18
