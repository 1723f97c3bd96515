"""Property-based fuzz of the capture loaders: mutated ``frameset.json`` documents, PNG and
PGM headers and manifests. Every example ends with a one-line ValueError/OSError or a
valid result; bounded in examples, time per example and memory."""

import json
import re
import struct
import zlib
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from capture import FrameSet, load_frameset, read_image, read_manifest  # noqa: E402
from tests.hostile.corpus import frameset_doc, png, raw_png, write_set  # noqa: E402

FUZZ = settings(
    max_examples=200,
    deadline=timedelta(seconds=3),
    database=None,  # no .hypothesis folder in the worktree
    derandomize=True,  # the same examples on every run and machine
    # memory_bound is meant to span all examples of a test, once
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.function_scoped_fixture,
    ],
)
MEMORY_BOUND = 1 << 30


def _status(key: str) -> int | None:
    try:
        found = re.search(rf"{key}:\s+(\d+) kB", Path("/proc/self/status").read_text())
    except OSError:
        return None
    return int(found.group(1)) * 1024 if found else None


@pytest.fixture
def memory_bound():
    """Fail the test when its peak resident memory grows by more than 1 GB (Linux)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        yield
        return
    base = _status("VmRSS")
    yield
    assert _status("VmHWM") - base < MEMORY_BOUND


def _outcome(load):
    """Run ``load``; a ValueError/OSError must be one line. Returns the result or None."""
    try:
        result = load()
    except (ValueError, OSError) as exc:
        hypothesis.event(f"refused: {type(exc).__name__}")
        message = str(exc)
        assert message and "\n" not in message and len(message) < 600, repr(message)
        return None
    hypothesis.event("accepted")
    return result


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=12,
)
KEYS = ["format", "version", "rig", "bit_depth", "exposure_s", "frames", "dark", "meta", "extra"]
FRAME_KEYS = ["light", "file", "timestamp", "position_m", "direction", "extra"]
FILES = [
    "f0.png",
    "f1.png",
    "f2.png",
    "../f0.png",
    "/etc/passwd",
    "",
    "sub/../f0.png",
    "frameset.json",
]


@st.composite
def mutated_documents(draw):
    """A valid frame set document with a few keys replaced, removed or added."""
    doc = frameset_doc(
        frames=[
            {
                "light": f"L{i}",
                "file": f"f{i}.png",
                "timestamp": 0.01 * i,
                "position_m": [0.1, 0.2, 1.0],
            }
            for i in range(3)
        ],
        dark={"file": "dark.png", "timestamp": 0.5},
        exposure_s=0.004,
        meta={"subject": "s1"},
    )
    for _ in range(draw(st.integers(1, 4))):
        where = draw(st.sampled_from(["top", "frame", "dark"]))
        if where == "top":
            target, key = doc, draw(st.sampled_from(KEYS))
        elif where == "frame" and isinstance(doc.get("frames"), list) and doc["frames"]:
            i = draw(st.integers(0, len(doc["frames"]) - 1))
            target = doc["frames"][i]
            key = draw(st.sampled_from(FRAME_KEYS))
        elif isinstance(doc.get("dark"), dict):
            target, key = doc["dark"], draw(st.sampled_from(["file", "timestamp", "extra"]))
        else:
            continue
        if not isinstance(target, dict):
            continue
        action = draw(st.sampled_from(["replace", "delete", "file"]))
        if action == "delete":
            target.pop(key, None)
        elif action == "file":
            target["file"] = draw(st.sampled_from(FILES))
        else:
            target[key] = draw(json_values)
    return doc


@pytest.fixture(scope="module")
def image_folder(tmp_path_factory):
    """A frame set folder of valid 8-bit images whose frameset.json each example rewrites."""
    images = {f"f{i}.png": png(np.full((8, 10), 100 + i, np.uint8)) for i in range(3)}
    images["dark.png"] = png(np.full((8, 10), 5, np.uint8))
    return write_set(tmp_path_factory.mktemp("fuzz") / "set", images)


def _check_frameset(result):
    if result is not None:
        assert isinstance(result, FrameSet)
        assert result.frames.shape == (3, 8, 10) and result.frames.dtype == np.float32


@FUZZ
@given(doc=mutated_documents())
def test_fuzz_frameset_documents(image_folder, memory_bound, doc):
    (image_folder / "frameset.json").write_text(json.dumps(doc))  # NaN/Infinity included
    _check_frameset(_outcome(lambda: load_frameset(image_folder)))


@FUZZ
@given(data=st.data())
def test_fuzz_frameset_bytes(image_folder, memory_bound, data):
    """Byte-level damage to a valid frameset.json: flips, cuts, insertions."""
    raw = bytearray(json.dumps(frameset_doc()).encode())
    for _ in range(data.draw(st.integers(1, 6))):
        op = data.draw(st.sampled_from(["flip", "cut", "insert"]))
        at = data.draw(st.integers(0, len(raw)))
        if op == "flip" and at < len(raw):
            raw[at] = data.draw(st.integers(0, 255))
        elif op == "cut":
            del raw[at : at + data.draw(st.integers(1, 20))]
        else:
            raw[at:at] = data.draw(
                st.sampled_from([b"[", b"{", b'"', b"\\", b"\xff", b"NaN", b"1e999", b"\x00"])
            )
    (image_folder / "frameset.json").write_bytes(bytes(raw))
    _check_frameset(_outcome(lambda: load_frameset(image_folder)))


def _ihdr_png(width, height, depth, colour, interlace, idat) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, interlace)
    data = raw_png(1, 1, idat=idat)
    crc = zlib.crc32(b"IHDR" + ihdr)
    return data[:16] + ihdr + struct.pack(">I", crc) + data[33:]


@st.composite
def png_headers(draw):
    """A PNG with a consistent-looking IHDR of any size and type, and some pixel data."""
    width = draw(st.integers(0, 2**32 - 1) | st.integers(1, 64))
    height = draw(st.integers(0, 2**32 - 1) | st.integers(1, 64))
    depth = draw(st.sampled_from([1, 2, 4, 8, 16, 3, 0, 255]))
    colour = draw(st.sampled_from([0, 2, 3, 4, 6, 1, 7]))
    rows = draw(st.integers(0, 64))
    idat = zlib.compress(bytes(rows * 129)) if draw(st.booleans()) else draw(st.binary(max_size=64))
    data = _ihdr_png(width, height, depth, colour, draw(st.integers(0, 2)), idat)
    cut = draw(st.none() | st.integers(0, len(data)))
    return data if cut is None else data[:cut]


@st.composite
def pgm_headers(draw):
    kind = draw(st.sampled_from([b"P5", b"P2", b"P6", b"P4", b"P1"]))
    numbers = draw(
        st.sampled_from([[10, 8, 255], [10, 8, 65535], [10, 8, 4095]])
        | st.lists(st.integers(0, 10**12) | st.integers(1, 70), min_size=3, max_size=3)
    )
    seps = [draw(st.sampled_from([b" ", b"\n", b"\n# c\n", b"\t", b"", b"x"])) for _ in range(3)]
    text = b"".join(str(n).encode() + s for n, s in zip(numbers, seps, strict=True))
    samples = draw(st.binary(max_size=200) | st.sampled_from([bytes(80), bytes(160), b"7 " * 80]))
    return kind + b"\n" + text + b"\n" + samples


def _image_set(folder: Path, first: bytes, ext: str, bit_depth: int) -> Path:
    dtype = np.uint8 if bit_depth == 8 else np.uint16
    import cv2

    images = {}
    for i in (1, 2):
        ok, buf = cv2.imencode(f".{ext}", np.full((8, 10), 100 + i, dtype))
        images[f"f{i}.{ext}"] = buf.tobytes()
    images[f"f0.{ext}"] = first
    return write_set(folder, images, frameset_doc(bit_depth=bit_depth, ext=ext))


@FUZZ
@given(data=png_headers(), bit_depth=st.sampled_from([8, 12, 16]))
def test_fuzz_png_headers(tmp_path_factory, memory_bound, data, bit_depth):
    _check_damaged_first_frame(tmp_path_factory, data, "png", bit_depth)


@FUZZ
@given(data=pgm_headers(), bit_depth=st.sampled_from([8, 12, 16]))
def test_fuzz_pgm_headers(tmp_path_factory, memory_bound, data, bit_depth):
    _check_damaged_first_frame(tmp_path_factory, data, "pgm", bit_depth)


def _check_damaged_first_frame(tmp_path_factory, data, ext, bit_depth):
    """A set whose first frame is ``data``: a clean refusal, or 8 x 10 frames read right."""
    folder = _image_set(tmp_path_factory.mktemp(ext) / "set", data, ext, bit_depth)
    result = _outcome(lambda: load_frameset(folder))
    if result is not None:
        assert result.frames.shape[1:] == (8, 10)
    image = _outcome(lambda: read_image(folder / f"f0.{ext}"))
    if image is not None:
        assert image.ndim == 2 and image.dtype == np.float32


@FUZZ
@given(
    rows=st.lists(
        st.dictionaries(
            st.sampled_from(["subject", "session", "path", "truth", "x"]), json_values, max_size=5
        ),
        max_size=4,
    ),
    paths=st.lists(
        st.sampled_from(["w1", "../w1", "/etc", "w1/../../x", "", "w1\x00"]), min_size=4, max_size=4
    ),
)
def test_fuzz_json_manifests(tmp_path_factory, memory_bound, rows, paths):
    folder = tmp_path_factory.mktemp("manifest")
    (folder / "w1").mkdir()
    for row, p in zip(rows, paths, strict=False):
        row.setdefault("path", p)
    path = folder / "m.json"
    path.write_text(json.dumps({"entries": rows}))
    entries = _outcome(lambda: read_manifest(path))
    for e in entries or []:
        assert e.path.is_relative_to(folder.resolve())
