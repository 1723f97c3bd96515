"""Face crop: Haar cascade and the central bright component, on synthetic and Yale B frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture import FrameSet, SyntheticBooth, apply_crop, crop_face, subtract_ambient
from tests.conftest import require_dataset


@pytest.fixture(scope="module")
def walkers():
    booth = SyntheticBooth(seed=0)
    out = []
    for subject in (1, 3):
        fs, truth = booth.render_walker(subject, 0, motion=False)
        out.append((subtract_ambient(fs)[0], truth))
    return out


def _box_mask(box, shape):
    x, y, w, h = box
    m = np.zeros(shape, dtype=bool)
    m[y : y + h, x : x + w] = True
    return m


@pytest.mark.parametrize("detector", ["bright", "auto"])
def test_crop_contains_the_face_and_little_else(walkers, detector):
    for af, truth in walkers:
        crop = crop_face(af, detector=detector)
        assert crop.method in ("haar", "bright")
        if detector == "bright":
            assert crop.method == "bright"
        box = _box_mask(crop.box, af.shape)
        kept = box[truth.face_mask].mean()
        assert kept > 0.9, (crop, kept)
        # Little else: the box is at most ~2.5x the face's bounding box and mostly object.
        rows, cols = np.nonzero(truth.face_mask)
        face_area = (np.ptp(rows) + 1) * (np.ptp(cols) + 1)
        assert box.sum() < 2.5 * face_area
        assert truth.object_mask[box].mean() > 0.45


def test_bright_fallback_on_a_face_haar_cannot_see(walkers):
    # A blank ellipse head on shoulders: no face features at all, but near and bright.
    h, w = 240, 320
    rows, cols = np.mgrid[0:h, 0:w]
    head = ((cols - 160) / 50.0) ** 2 + ((rows - 90) / 65.0) ** 2 <= 1
    body = ((cols - 160) / 140.0) ** 2 + ((rows - 260) / 80.0) ** 2 <= 1
    neck = (np.abs(cols - 160) < 22) & (rows > 140) & (rows < 200)
    img = np.where(head | body | neck, 0.5, 0.02).astype(np.float32)
    img += np.random.default_rng(0).normal(0, 0.005, img.shape).astype(np.float32)
    frames = np.clip(np.stack([img, img * 0.9, img * 1.1]), 0, None)
    crop = crop_face(frames, detector="auto", pad=0.0)
    assert crop.method == "bright"
    assert crop.attempts["haar"] != "found"
    x, y, bw, bh = crop.raw_box
    assert abs(x - 110) <= 3 and abs(x + bw - 211) <= 3
    assert abs(y - 25) <= 3
    assert 150 <= y + bh <= 200  # cut at the neck, not at the shoulders
    with pytest.raises(ValueError, match="no face found"):
        crop_face(frames, detector="haar")


def test_apply_crop_records_the_box(walkers):
    af, truth = walkers[0]
    crop = crop_face(af, detector="bright")
    out = apply_crop(af, crop)
    x, y, w, h = crop.box
    assert out.shape == (h, w)
    np.testing.assert_array_equal(out.frames, af.frames[:, y : y + h, x : x + w])
    rec = out.meta["crop"]
    assert rec["origin"] == [x, y]
    assert rec["principal_point_shift"] == [-x, -y]
    assert rec["method"] == "bright"
    # Nested crops compose their offsets.
    inner = crop_face(out, detector="bright", pad=0.0)
    twice = apply_crop(out, inner)
    assert twice.meta["crop"]["origin"] == [x + inner.box[0], y + inner.box[1]]
    assert apply_crop(truth.face_mask, crop).shape == (h, w)


def test_crop_errors():
    frames = np.zeros((3, 64, 64), dtype=np.float32)
    with pytest.raises(ValueError, match="detector must be one of"):
        crop_face(frames, detector="dnn")
    with pytest.raises(ValueError, match="no face found"):
        crop_face(frames)
    fs = FrameSet(frames=frames + 0.1, dark=frames[0], light_ids=("a", "b", "c"))
    with pytest.raises(ValueError, match="dark frame"):
        crop_face(fs)


def test_haar_finds_yaleb_faces_in_ambient_frames(datasets):
    root = require_dataset(datasets, "yaleb_cropped")
    paths = sorted(root.glob("yaleB*/yaleB*_P00_Ambient.pgm"))
    paths = [p for p in paths if int(p.name[5:7]) >= 11]  # the 640x480 full frames
    if len(paths) < 5:
        pytest.skip(f"too few 640x480 Yale B ambient frames under {root}")
    found = {}
    for path in paths:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32)
        assert img.shape == (480, 640)
        try:
            crop = crop_face(img, detector="haar")
        except ValueError as exc:
            assert "no face found" in str(exc)
            continue
        assert crop.method == "haar"
        found[path.name] = crop.raw_box
    # Ambient-only frames of back-lit, dark faces; all but the nearly black ones.
    assert len(found) >= 0.9 * len(paths), sorted(set(p.name for p in paths) - set(found))
    for x, y, w, h in found.values():
        # A face of a person seated about a metre from the camera: ~200-300 px wide,
        # in the middle band of the frame.
        assert 180 <= w <= 320 and abs(w - h) <= 2
        assert 0 <= x and x + w <= 640 and 0 <= y and y + h <= 480
        assert 120 <= x + w / 2 <= 520


def _iou(a, b):
    ax, ay, aw, ah = a
    bx, by, bw, bh = b
    iw = max(0, min(ax + aw, bx + bw) - max(ax, bx))
    ih = max(0, min(ay + ah, by + bh) - max(ay, by))
    inter = iw * ih
    return inter / float(aw * ah + bw * bh - inter)


def test_real_face_under_near_leds_both_detectors_agree(datasets):
    # Queau et al.'s Human1: a real face under near LEDs plus an ambient frame (camera
    # JPGs, so only qualitative: decoded with a 2.2 gamma, at 1/8 size).
    root = require_dataset(datasets, "nearps_faces") / "Human1"
    lit = sorted(root.glob("photometric_sample_jpg_000*.png"))
    ambient = root / "photometric_sample_jpg_ambient.png"
    if len(lit) < 3 or not ambient.exists():
        pytest.skip(f"Human1 frames not found under {root}")

    def load(path):
        img = cv2.imread(str(path), cv2.IMREAD_REDUCED_GRAYSCALE_8)
        return (img.astype(np.float32) / 255.0) ** 2.2

    frames = np.maximum(np.stack([load(p) for p in lit]) - load(ambient), 0.0)
    haar = crop_face(frames, detector="haar")
    bright = crop_face(frames, detector="bright")
    assert haar.method == "haar" and bright.method == "bright"
    assert _iou(haar.raw_box, bright.raw_box) > 0.5, (haar.raw_box, bright.raw_box)
    h, w = frames.shape[1:]
    x, y, bw, bh = haar.raw_box
    assert 0.25 * w < x + bw / 2 < 0.75 * w and 0.15 * h < y + bh / 2 < 0.85 * h
