"""Yale B loader: light directions, the subsets and their counts, the sign convention."""

import numpy as np
import pytest

from capture import (
    YALEB_SUBSET_COUNTS,
    load_yaleb,
    parse_yaleb_name,
    yaleb_light_direction,
    yaleb_subset,
)
from tests.conftest import require_dataset

# the 64 lights of the frontal pose (azimuth, elevation), as in every subject's folder
_LIGHTS = [
    (0, 0), (0, 20), (0, 45), (0, 90), (0, -20), (0, -35), (5, 10), (5, -10), (10, 0),
    (10, -20), (15, 20), (20, 10), (20, -10), (20, -40), (25, 0), (35, 15), (35, 40),
    (35, 65), (35, -20), (50, 0), (50, -40), (60, 20), (60, -20), (70, 0), (70, 45),
    (70, -35), (85, 20), (85, -20), (95, 0), (110, 15), (110, 40), (110, 65), (110, -20),
    (120, 0), (130, 20),
]  # fmt: skip
_LIGHTS = _LIGHTS + [(-a, e) for a, e in _LIGHTS if a != 0]


def test_the_64_lights_split_7_12_12_14_19():
    assert len(_LIGHTS) == 64
    a, e = np.array(_LIGHTS, dtype=float).T
    counts = np.bincount(yaleb_subset(a, e), minlength=6)[1:]
    assert list(counts) == [YALEB_SUBSET_COUNTS[k] for k in range(1, 6)] == [7, 12, 12, 14, 19]
    # the two A+-035E+40 lights at 51.1 degrees belong to subset 3 (rounded to whole degrees)
    assert list(yaleb_subset([35, -35], [40, 40])) == [3, 3]
    assert yaleb_subset(0, 90) == 5 and yaleb_subset(0, 0) == 1 and yaleb_subset(25, 0) == 2


def test_light_direction_convention():
    d = yaleb_light_direction([0, 90, 0, -90], [0, 0, 90, 0])
    np.testing.assert_allclose(d, [[0, 0, 1], [-1, 0, 0], [0, 1, 0], [1, 0, 0]], atol=1e-12)
    a, e = np.array(_LIGHTS, dtype=float).T
    np.testing.assert_allclose(np.linalg.norm(yaleb_light_direction(a, e), axis=1), 1.0)
    # the angle to the camera axis is arccos(cos A cos E)
    np.testing.assert_allclose(
        yaleb_light_direction(a, e)[:, 2], np.cos(np.deg2rad(a)) * np.cos(np.deg2rad(e))
    )


def test_parse_names():
    assert parse_yaleb_name("yaleB05_P00A-035E+40.pgm") == ("yaleB05", -35, 40, False)
    assert parse_yaleb_name("yaleB11_P00A+095E+00.pgm.bad") == ("yaleB11", 95, 0, True)
    assert parse_yaleb_name("yaleB05_P00_Ambient.pgm") is None
    assert parse_yaleb_name("yaleB05_P00.info") is None


def test_loader_counts_and_bad_frames(datasets):
    root = require_dataset(datasets, "yaleb_cropped")
    d = load_yaleb(root, subjects=["yaleB01", 11], size=(48, 42))
    assert d.subjects == ("yaleB01", "yaleB11")
    assert d.images.shape == (128, 48, 42) and d.images.dtype == np.float32
    for k in range(2):
        counts = np.bincount(d.subset[d.labels == k], minlength=6)[1:]
        assert list(counts) == [7, 12, 12, 14, 19]
    # yaleB11 has frames flagged bad: kept and marked
    assert d.bad[d.labels == 1].sum() >= 1 and not d.bad[d.labels == 0].any()
    # B01's ambient image is cropped like the lit ones; B11's is a full frame, left out
    assert set(d.ambient) == {"yaleB01"} and d.ambient["yaleB01"].shape == (48, 42)
    without = load_yaleb(root, subjects=[11], include_bad=False)
    assert len(without.labels) == 64 - int(d.bad.sum())
    assert without.images.shape[1:] == (192, 168)
    s1 = d.select(d.subset == 1)
    assert len(s1.labels) == 14 and set(s1.subset) == {1}
    with pytest.raises(ValueError, match="not found"):
        load_yaleb(root, subjects=["yaleB14"])


def test_sign_convention_against_the_images(datasets):
    root = require_dataset(datasets, "yaleb_cropped")
    d = load_yaleb(root, subjects=[1, 2, 3], size=(48, 42))

    def image(k, a, e):
        i = np.flatnonzero((d.labels == k) & (d.azimuth == a) & (d.elevation == e))[0]
        return d.images[i], d.light_directions[i]

    for k in range(3):
        for a in (95, -95, 50, -50):
            img, s = image(k, a, 0)
            if img.mean() < 5:  # a few A+095 frames are nearly black
                continue
            left, right = img[:, :21].mean(), img[:, 21:].mean()
            assert (right > left) == (s[0] > 0)  # the light's x side is the bright half
        # light from above (y > 0) brightens the upper half (small rows) relative to below
        up, s_up = image(k, 0, 45)
        down, s_down = image(k, 0, -35)
        assert s_up[1] > 0 > s_down[1]
        assert up[:24].mean() / up[24:].mean() > down[:24].mean() / down[24:].mean()


def _tiny_set(images):
    from capture import YaleBSet

    n = len(images)
    names = [f"yaleB01_P00A+000E+00_{i}.pgm" for i in range(n)]
    zeros = np.zeros(n)
    return YaleBSet.from_angles(images, ("yaleB01",), zeros, zeros, zeros, bad=zeros, names=names)


def test_resized_translates_by_whole_pixels_then_averages_blocks():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, size=(8, 12))
    data = _tiny_set([img, 2 * img])
    small = data.resized((4, 6))
    blocks = data.images.reshape(2, 4, 2, 6, 2).mean(axis=(2, 4))
    np.testing.assert_allclose(small.images, blocks, rtol=1e-5)
    assert small.names == data.names and np.array_equal(small.labels, data.labels)
    # one pixel down and two to the left: rows and columns move, the border repeats its edge
    moved = data.resized((8, 12), shift=(1, -2)).images[0]
    np.testing.assert_allclose(moved[1:, :-2], img[:-1, 2:], rtol=1e-6)
    np.testing.assert_allclose(moved[0, :-2], img[0, 2:], rtol=1e-6)
    np.testing.assert_allclose(moved[1:, -1], img[:-1, -1], rtol=1e-6)
    # a two-pixel shift at the source is a one-pixel shift of the half-size grid
    np.testing.assert_allclose(
        data.resized((4, 6), shift=(2, 0)).images[:, 1:], small.images[:, :-1], rtol=1e-5
    )
    with pytest.raises(ValueError, match="shift must be whole pixels"):
        data.resized((4, 6), shift=(0.5, 0))
    with pytest.raises(ValueError, match="size must be"):
        data.resized((0, 6))
