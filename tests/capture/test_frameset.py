"""Frame sets: validation, quality figures, and the on-disk round trip."""

import json

import cv2
import numpy as np
import pytest

from capture import FrameSet, load_frameset, read_image, save_frameset


def _frameset(bit_depth=12, n=4, shape=(24, 32), seed=0, dark=True):
    rng = np.random.default_rng(seed)
    top = 2**bit_depth - 1 if bit_depth else None
    lit = rng.uniform(0.2, 0.9, size=(n, *shape))
    amb = rng.uniform(0.0, 0.1, size=shape)
    if top:
        lit = np.rint(lit * top) / top
        amb = np.rint(amb * top) / top
    return FrameSet(
        frames=lit.astype(np.float32),
        dark=amb.astype(np.float32) if dark else None,
        light_ids=tuple(f"L{i + 1}" for i in range(n)),
        rig="test-rig",
        light_positions=rng.normal(size=(n, 3)),
        timestamps=np.arange(n) * 0.01,
        dark_timestamp=n * 0.01,
        exposure_s=0.004,
        bit_depth=bit_depth,
        meta={"subject": "s1", "note": "round trip"},
    )


@pytest.mark.parametrize("bit_depth", [8, 12, 16, None])
def test_round_trip_is_exact(tmp_path, bit_depth):
    fs = _frameset(bit_depth)
    save_frameset(fs, tmp_path / "fs")
    back = load_frameset(tmp_path / "fs")
    assert back.frames.dtype == np.float32
    np.testing.assert_array_equal(back.frames, fs.frames)
    np.testing.assert_array_equal(back.dark, fs.dark)
    np.testing.assert_array_equal(back.light_positions, fs.light_positions)
    np.testing.assert_array_equal(back.timestamps, fs.timestamps)
    assert back.light_ids == fs.light_ids
    assert back.rig == "test-rig" and back.meta == fs.meta and back.bit_depth == bit_depth
    assert back.dark_timestamp == fs.dark_timestamp and back.exposure_s == fs.exposure_s
    # Saving the loaded frame set again writes the same bytes.
    save_frameset(back, tmp_path / "again")
    for name in (p.name for p in (tmp_path / "fs").iterdir() if p.suffix != ".json"):
        assert (tmp_path / "fs" / name).read_bytes() == (tmp_path / "again" / name).read_bytes()


def test_frames_without_dark_round_trip(tmp_path):
    fs = _frameset(8, dark=False)
    back = load_frameset(save_frameset(fs, tmp_path / "fs"))
    assert back.dark is None


def test_save_refuses_existing_folder_and_leaves_no_partial(tmp_path):
    fs = _frameset(8)
    save_frameset(fs, tmp_path / "fs")
    with pytest.raises(FileExistsError, match="already exists"):
        save_frameset(fs, tmp_path / "fs")
    bad = fs.replace(frames=fs.frames * 3.0, dark=None)  # values above full scale
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\]"):
        save_frameset(bad, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["fs"]


def test_reads_pgm_and_tiff(tmp_path):
    codes = np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000
    cv2.imwrite(str(tmp_path / "a.pgm"), codes)
    cv2.imwrite(str(tmp_path / "a.tif"), codes)
    np.testing.assert_array_equal(read_image(tmp_path / "a.pgm") * 65535, codes)
    np.testing.assert_array_equal(read_image(tmp_path / "a.tif") * 65535, codes)


def _write_set(tmp_path, files, doc_changes=None):
    folder = tmp_path / "set"
    folder.mkdir()
    for name, img in files.items():
        cv2.imwrite(str(folder / name), img)
    doc = {
        "format": "facebooth-frameset",
        "version": 1,
        "rig": "r",
        "bit_depth": 8,
        "frames": [{"light": f"L{i}", "file": f"f{i}.png"} for i in range(len(files))],
        "dark": None,
    }
    doc.update(doc_changes or {})
    (folder / "frameset.json").write_text(json.dumps(doc))
    return folder


def _imgs(n=3, shape=(8, 10)):
    return {f"f{i}.png": np.full(shape, 100 + i, np.uint8) for i in range(n)}


def test_missing_frame(tmp_path):
    files = _imgs()
    folder = _write_set(tmp_path, files)
    (folder / "f1.png").unlink()
    with pytest.raises(FileNotFoundError, match="f1.png"):
        load_frameset(folder)


def test_unreadable_frame(tmp_path):
    folder = _write_set(tmp_path, _imgs())
    (folder / "f2.png").write_bytes(b"not a png at all")
    with pytest.raises(ValueError, match="unreadable"):
        load_frameset(folder)


def test_frames_of_different_sizes(tmp_path):
    files = _imgs()
    files["f2.png"] = np.zeros((9, 10), np.uint8)
    with pytest.raises(ValueError, match="frames differ in size"):
        load_frameset(_write_set(tmp_path, files))


def test_fewer_than_three_lit_frames(tmp_path):
    with pytest.raises(ValueError, match="at least 3 lit frames"):
        load_frameset(_write_set(tmp_path, _imgs(2)))


def test_non_finite_values():
    frames = np.ones((3, 4, 4), np.float32)
    frames[1, 2, 2] = np.nan
    with pytest.raises(ValueError, match=r"frames \[1\] hold NaN"):
        FrameSet(frames=frames, light_ids=("a", "b", "c"))


def test_dark_brighter_than_lit():
    frames = np.full((3, 4, 4), 0.2, np.float32)
    with pytest.raises(ValueError, match="dark frame is brighter"):
        FrameSet(frames=frames, light_ids=("a", "b", "c"), dark=np.full((4, 4), 0.5, np.float32))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("{not json", "not valid JSON"),
        ('{"format": "other", "version": 1}', "'format' must be"),
        ('{"format": "facebooth-frameset", "version": 7}', "unsupported version 7"),
        ('{"format": "facebooth-frameset", "version": 1}', "missing key 'frames'"),
        (
            '{"format": "facebooth-frameset", "version": 1, "frames": [{"file": "f0.png"}]}',
            "missing key 'light'",
        ),
    ],
)
def test_wrong_json(tmp_path, text, message):
    folder = _write_set(tmp_path, _imgs())
    (folder / "frameset.json").write_text(text)
    with pytest.raises(ValueError, match=message):
        load_frameset(folder)


def test_missing_json(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="has no frameset.json"):
        load_frameset(tmp_path / "empty")


def test_colour_frame_refused(tmp_path):
    files = _imgs()
    files["f0.png"] = np.zeros((8, 10, 3), np.uint8)
    with pytest.raises(ValueError, match="single-channel"):
        load_frameset(_write_set(tmp_path, files))


def test_quality_reports_saturation_and_darkness():
    frames = np.full((3, 10, 10), 0.5, np.float32)
    frames[0, :2, :] = 1.0  # 20 % saturated in the first frame
    frames[:, 5:, :] = 0.0  # half of the image dark everywhere
    fs = FrameSet(frames=frames, light_ids=("a", "b", "c"), bit_depth=12)
    q = fs.quality()
    assert q["saturated_fraction"] == {"a": pytest.approx(0.2), "b": 0.0, "c": 0.0}
    assert q["saturated_any_fraction"] == pytest.approx(0.2)
    assert q["too_dark_fraction"] == pytest.approx(0.5)


def test_validation_messages_name_the_field():
    frames = np.ones((3, 4, 4), np.float32)
    with pytest.raises(ValueError, match="light_ids must name each of the 3 frames"):
        FrameSet(frames=frames, light_ids=("a", "b"))
    with pytest.raises(ValueError, match="light_ids must be unique"):
        FrameSet(frames=frames, light_ids=("a", "a", "b"))
    with pytest.raises(ValueError, match="dark must have the frames' size"):
        FrameSet(frames=frames, light_ids=("a", "b", "c"), dark=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"frames must have shape \(n_lights, H, W\)"):
        FrameSet(frames=np.ones((4, 4)), light_ids=("a",))
