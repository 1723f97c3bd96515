"""Frame sets: validation, quality figures, and the on-disk round trip."""

import json
import struct
import time
import tracemalloc
import zlib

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


# Bounded input (issue 17): each of these failed on the code before it.


def test_json_that_is_not_an_object_or_too_deep_gives_one_line_value_error(tmp_path):
    folder = _write_set(tmp_path, _imgs())
    for text in ("[]", "[" * 100_000, "[" * 100_000 + "]" * 100_000, b"\xff\xfe{"):
        raw = text if isinstance(text, bytes) else text.encode()
        (folder / "frameset.json").write_bytes(raw)
        with pytest.raises(ValueError, match="JSON object|nested too deeply|UTF-8") as info:
            load_frameset(folder)
        assert "\n" not in str(info.value)


def _zero_png(width, height):
    z = zlib.compressobj(9)
    row = bytes(width + 1)
    idat = b"".join(z.compress(row) for _ in range(height)) + z.flush()

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def test_image_size_is_read_from_the_header_before_decoding(tmp_path):
    folder = _write_set(tmp_path, _imgs())
    bomb = _zero_png(20000, 20000)  # 389 KB for 400 megapixels
    assert len(bomb) < 500_000
    (folder / "f1.png").write_bytes(bomb)
    tracemalloc.start()
    start = time.perf_counter()
    try:
        with pytest.raises(
            ValueError, match=r"f1.png: 20000x20000 pixels .* limit of 50 megapixels"
        ):
            load_frameset(folder)
        with pytest.raises(ValueError, match="limit of 50 megapixels"):
            read_image(folder / "f1.png")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert time.perf_counter() - start < 1.0
    assert peak < 20_000_000


def test_frames_are_checked_against_the_rig_size(tmp_path):
    from capture import default_rig

    rig = default_rig()
    folder = _write_set(tmp_path, _imgs())
    with pytest.raises(ValueError, match=r"f0.png is 10x8 pixels; rig 'photoface-default' takes"):
        load_frameset(folder, rig=rig)
    w, h = rig.image_size
    (tmp_path / "ok").mkdir()
    big = _write_set(tmp_path / "ok", _imgs(shape=(h, w)))
    assert load_frameset(big, rig=rig).shape == (h, w)


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("../other/set/f0.png", r"must stay inside .* \(with '\.\.'\)"),
        ("{other}/f0.png", "got absolute"),
        ("link.png", "symbolic link leading outside"),
    ],
)
def test_frame_paths_stay_inside_the_folder(tmp_path, name, message):
    (tmp_path / "other").mkdir()
    other = _write_set(tmp_path / "other", _imgs())  # another walker's valid images
    folder = _write_set(tmp_path, _imgs())
    (folder / "link.png").symlink_to(other / "f0.png")
    doc = json.loads((folder / "frameset.json").read_text())
    doc["frames"][0]["file"] = name.format(other=other)
    (folder / "frameset.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=message):
        load_frameset(folder)


def test_symlink_inside_the_folder_is_followed(tmp_path):
    folder = _write_set(tmp_path, _imgs())
    (folder / "sub").mkdir()
    (folder / "f0.png").rename(folder / "sub" / "f0.png")
    (folder / "f0.png").symlink_to(folder / "sub" / "f0.png")
    assert load_frameset(folder).frames[0, 0, 0] == pytest.approx(100 / 255)


@pytest.mark.parametrize(
    ("bit_depth", "image", "message"),
    [
        (12, np.full((8, 10), 100, np.uint8), "12-bit frames must be stored as 16-bit"),
        (8, np.full((8, 10), 100, np.uint16), "8-bit frames must be stored as 8-bit"),
        (None, np.full((8, 10), 100, np.uint16), "declares float frames"),
        (12, np.full((8, 10), 0.5, np.float32), "12-bit frames must be stored as 16-bit"),
    ],
)
def test_declared_bit_depth_must_match_the_file(tmp_path, bit_depth, image, message):
    ext = "tif" if image.dtype == np.float32 else "png"
    folder = tmp_path / "set"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"f{i}.{ext}"), image)
    doc = {
        "format": "facebooth-frameset",
        "version": 1,
        "bit_depth": bit_depth,
        "frames": [{"light": f"L{i}", "file": f"f{i}.{ext}"} for i in range(3)],
    }
    (folder / "frameset.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=message):
        load_frameset(folder)


@pytest.mark.parametrize("bit_depth", [10, 14])
def test_round_trip_of_other_depths(tmp_path, bit_depth):
    fs = _frameset(bit_depth)
    back = load_frameset(save_frameset(fs, tmp_path / "fs"))
    np.testing.assert_array_equal(back.frames, fs.frames)
    assert back.bit_depth == bit_depth


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"exposure_s": "fast"}, "'exposure_s' must be a number"),
        ({"version": True}, "unsupported version True"),
        ({"extra": 1}, r"unknown keys \['extra'\]"),
        ({"frames": [{"light": "L", "file": f"f{i}.png"} for i in range(3)]}, "unique"),
        (
            {
                "frames": [
                    {"light": f"L{i}", "file": "f0.png", "position_m": [{}, 0, 0]} for i in range(3)
                ]
            },
            "must be a number",
        ),
    ],
)
def test_wrong_types_are_refused_before_any_image_is_read(tmp_path, change, message):
    folder = _write_set(tmp_path, _imgs(), change)
    with pytest.raises(ValueError, match=message):
        load_frameset(folder)
