"""A corpus of hostile inputs for the loaders: frame sets, paths, images, manifests, rigs,
calibrations and database URLs (252 cases).

Groups: ``frameset.json``, ``paths``, ``images``, ``manifests``, ``rigs`` (the capture
loaders), ``calibration`` (calibration folders, ``tests/hostile/corpus_calibration.py``)
and ``urls`` (``--db`` URLs, ``tests/hostile/corpus_urls.py``).

Every case is built in a temporary folder (no binaries in the repository) and run by
``tests/hostile/test_hostile.py``: it must end with a one-line ``ValueError`` / ``OSError``
or, for the few well-formed cases, with a correct result, within a memory and a time
bound. ``python -m tests.hostile.corpus OUT`` writes the corpus to ``OUT`` (one folder per
case) to feed it to the command line by hand.

The corpus uses only the public ``capture`` and ``facebooth.booth`` APIs, so that it runs
on older code as well (to tell what each case gave before); the calibration group calls
the loader the commands import, which no public API exposes.
"""

from __future__ import annotations

import json
import os
import struct
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

REFUSED = "refused"
ACCEPTED = "accepted"


@dataclass(frozen=True)
class Case:
    """One hostile input.

    ``build(folder)`` writes the input under ``folder`` and returns a callable that loads
    it; ``expect`` is :data:`REFUSED` (a one-line ValueError/OSError whose message matches
    ``match``) or :data:`ACCEPTED` (``check(result)`` must hold).
    """

    name: str
    group: str
    build: Callable[[Path], Callable[[], object]]
    expect: str = REFUSED
    match: str = ""
    check: Callable[[object], bool] | None = None
    errors: tuple[type[BaseException], ...] = ()
    """Error types refused with besides ValueError/OSError (the gallery's own errors)."""


# --------------------------------------------------------------------------- builders


def png(array) -> bytes:
    ok, buf = cv2.imencode(".png", np.asarray(array))
    assert ok
    return buf.tobytes()


def _chunk(kind: bytes, data: bytes, *, crc_ok: bool = True) -> bytes:
    crc = zlib.crc32(kind + data) ^ (0 if crc_ok else 1)
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)


def raw_png(width, height, depth=8, colour=0, idat=b"", *, crc_ok=True) -> bytes:
    """A PNG whose IHDR says anything, followed by ``idat`` (compressed rows) and IEND."""
    ihdr = struct.pack(">IIBBBBB", width, height, depth, colour, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", ihdr, crc_ok=crc_ok)
        + _chunk(b"IDAT", idat)
        + _chunk(b"IEND", b"")
    )


def zero_png(width, height) -> bytes:
    """A true 8-bit grey PNG of zeros, compressed row by row (a 20000x20000 one is 389 KB)."""
    z = zlib.compressobj(9)
    row = bytes(width + 1)
    parts = [z.compress(row) for _ in range(height)]
    parts.append(z.flush())
    return raw_png(width, height, idat=b"".join(parts))


def tiff(width, height, data=b"", extra=None, *, big_endian=False) -> bytes:
    """An uncompressed grey TIFF whose directory says anything (``extra``: tag -> values)."""
    bo = ">" if big_endian else "<"
    tags = {256: [width], 257: [height], 258: [8], 259: [1], 262: [1], 277: [1], 279: [len(data)]}
    tags.update(extra or {})
    n = len(tags) + (0 if 273 in tags else 1)
    data_at = 8 + 2 + 12 * n + 4
    tags.setdefault(273, [data_at])
    out = (b"MM\x00*" if big_endian else b"II*\x00") + struct.pack(bo + "IH", 8, len(tags))
    for tag in sorted(tags):
        values = tags[tag]
        typ, fmt = (3, "H") if max(values) < 65536 and tag not in (273, 279) else (4, "I")
        field = struct.pack(bo + fmt * len(values), *values)
        if len(field) > 4:
            raise ValueError("keep tags short in the corpus")
        out += struct.pack(bo + "HHI", tag, typ, len(values)) + field.ljust(4, b"\x00")
    return out + b"\x00\x00\x00\x00" + data


def frameset_doc(n=3, *, bit_depth=8, ext="png", **changes) -> dict:
    doc = {
        "format": "facebooth-frameset",
        "version": 1,
        "rig": "r",
        "bit_depth": bit_depth,
        "frames": [{"light": f"L{i}", "file": f"f{i}.{ext}"} for i in range(n)],
        "dark": None,
    }
    doc.update(changes)
    return doc


def write_set(folder: Path, images=None, doc=None, *, text=None) -> Path:
    """A frame set folder: ``images`` (name -> bytes), and ``doc`` or raw ``text``."""
    folder.mkdir(parents=True, exist_ok=True)
    if images is None:
        images = {f"f{i}.png": png(np.full((8, 10), 100 + i, np.uint8)) for i in range(3)}
    for name, data in images.items():
        (folder / name).write_bytes(data)
    raw = text if text is not None else json.dumps(doc if doc is not None else frameset_doc())
    (folder / "frameset.json").write_bytes(raw if isinstance(raw, bytes) else raw.encode())
    return folder


def _load(folder: Path, **kwargs):
    from capture import load_frameset

    return lambda: load_frameset(folder, **kwargs)


def json_case(name, text, match="", *, expect=REFUSED, check=None, group="frameset.json"):
    def build(tmp):
        return _load(write_set(tmp / "set", text=text))

    return Case(name, group, build, expect, match, check)


def doc_case(name, match="", *, images=None, group="frameset.json", **changes):
    def build(tmp):
        return _load(write_set(tmp / "set", images, frameset_doc(**changes)))

    return Case(name, group, build, REFUSED, match)


def image_case(name, data: bytes, match="", *, bit_depth=8, expect=REFUSED, check=None, ext=None):
    """A frame set whose first image is ``data`` (the others: valid 8x10 images)."""
    ext = ext or "png"

    def build(tmp):
        good = {8: np.uint8, None: np.float32}.get(bit_depth, np.uint16)
        others = np.full((8, 10), 100, good)
        images = {f"f{i}.{ext}": _encode(others + i, ext) for i in (1, 2)}
        images[f"f0.{ext}"] = data
        return _load(write_set(tmp / "set", images, frameset_doc(bit_depth=bit_depth, ext=ext)))

    return Case(name, "images", build, expect, match, check)


def _encode(array, ext):
    ok, buf = cv2.imencode(f".{ext}", array)
    assert ok
    return buf.tobytes()


def _shape(h, w):
    return lambda fs: fs.frames.shape[1:] == (h, w)


# --------------------------------------------------------------------------- cases

DEEP = "[" * 100_000
DEEP_CLOSED = "[" * 100_000 + "]" * 100_000
DEEP_META = json.dumps(frameset_doc(meta={"a": json.loads("[" * 60 + "]" * 60)}))


def _frameset_json_cases():
    good = frameset_doc()
    ok = json.dumps(good)
    return [
        json_case("json list []", "[]", "JSON object"),
        json_case("json 100000 [ unterminated", DEEP, "nested too deeply|not valid JSON"),
        json_case("json 100000 [ balanced", DEEP_CLOSED, "nested too deeply"),
        json_case("json meta nested 60 deep", DEEP_META, "nested too deeply"),
        json_case("json empty object", "{}", "'format'"),
        json_case("json null", "null", "JSON object"),
        json_case("json number", "42", "JSON object"),
        json_case("json empty file", "", "not valid JSON"),
        json_case(
            "json non-UTF-8 (latin-1)", ok.replace('"r"', '"r\xe9"').encode("latin-1"), "UTF-8"
        ),
        json_case("json UTF-16", ok.encode("utf-16"), "UTF-8|not valid JSON"),
        json_case(
            "json NaN timestamp",
            ok.replace('"file": "f0.png"', '"file": "f0.png", "timestamp": NaN'),
            "NaN",
        ),
        json_case("json Infinity exposure", ok[:-1] + ', "exposure_s": Infinity}', "Infinity"),
        json_case(
            "json 1e999 timestamp",
            ok.replace('"file": "f0.png"', '"file": "f0.png", "timestamp": 1e999'),
            "out of range",
        ),
        json_case(
            "json 5000-digit integer", ok[:-1] + ', "exposure_s": ' + "9" * 5000 + "}", "too large"
        ),
        json_case("json duplicate keys", ok[:-1] + ', "bit_depth": 12}', "duplicate keys"),
        json_case("json 2 MB of padding", ok + " " * 2_000_000, "bytes"),
        json_case(
            "json lone surrogate light id", ok.replace('"L0"', '"\\ud800"'), "Unicode|printable"
        ),
    ]


def _frameset_document_cases():
    """Well-formed JSON whose document is wrong: keys, types, counts."""
    return [
        doc_case("version true", "unsupported version", version=True),
        doc_case("version '1'", "unsupported version", version="1"),
        doc_case("version 1.0", "unsupported version", version=1.0),
        doc_case("bit_depth true", "bit_depth", bit_depth=True),
        doc_case("bit_depth 13", "bit_depth", bit_depth=13),
        doc_case("bit_depth '8'", "bit_depth", bit_depth="8"),
        doc_case("exposure_s string", "exposure_s", exposure_s="fast"),
        doc_case("exposure_s negative", "exposure_s", exposure_s=-1),
        doc_case("frames an object", "'frames' must be list", frames={"a": 1}),
        doc_case(
            "frames 10000 records of one image",
            "at most",
            frames=[{"light": f"L{i}", "file": "f0.png"} for i in range(10_000)],
        ),
        doc_case("frames of numbers", "must be an object", frames=[1, 2, 3]),
        doc_case(
            "light id a number",
            "'light' must be str",
            frames=[{"light": i, "file": f"f{i}.png"} for i in range(3)],
        ),
        doc_case(
            "light id with a newline",
            "printable",
            frames=[{"light": f"L\n{i}", "file": f"f{i}.png"} for i in range(3)],
        ),
        doc_case(
            "duplicate light ids",
            "unique",
            frames=[{"light": "L", "file": f"f{i}.png"} for i in range(3)],
        ),
        doc_case(
            "unknown key (typo timestmap)",
            "unknown keys",
            frames=[{"light": f"L{i}", "file": f"f{i}.png", "timestmap": 1.0} for i in range(3)],
        ),
        doc_case(
            "position_m of 2 numbers",
            "3 numbers",
            frames=[
                {"light": f"L{i}", "file": f"f{i}.png", "position_m": [0, 1]} for i in range(3)
            ],
        ),
        doc_case(
            "position_m of objects",
            "number",
            frames=[
                {"light": f"L{i}", "file": f"f{i}.png", "position_m": [{}, {}, {}]}
                for i in range(3)
            ],
        ),
        doc_case(
            "position_m of strings",
            "number",
            frames=[
                {"light": f"L{i}", "file": f"f{i}.png", "position_m": ["a", "b", "c"]}
                for i in range(3)
            ],
        ),
        doc_case(
            "timestamp for some frames only",
            "some frames but not all",
            frames=[{"light": "L0", "file": "f0.png", "timestamp": 1.0}]
            + [{"light": f"L{i}", "file": f"f{i}.png"} for i in (1, 2)],
        ),
        doc_case("meta a list", "'meta' must be an object", meta=[1]),
        doc_case("rig a number", "'rig' must be a string", rig=7),
        doc_case("dark a string", "'dark' must be an object", dark="dark.png"),
        doc_case("dark without file", "missing key 'file'", dark={"timestamp": 1.0}),
        Case(
            "frameset.json is a folder",
            "frameset.json",
            _manifest_folder,
            REFUSED,
            "folder|no frameset.json",
        ),
        Case(
            "frameset.json is a FIFO",
            "frameset.json",
            _manifest_fifo,
            REFUSED,
            "regular file|no frameset.json",
        ),
        Case(
            "frameset.json symlink to outside",
            "frameset.json",
            _manifest_symlink_out,
            REFUSED,
            "outside",
        ),
    ]


def _manifest_folder(tmp):
    folder = write_set(tmp / "set")
    (folder / "frameset.json").unlink()
    (folder / "frameset.json").mkdir()
    return _load(folder)


def _manifest_fifo(tmp):
    folder = write_set(tmp / "set")
    (folder / "frameset.json").unlink()
    os.mkfifo(folder / "frameset.json")
    return _load(folder)


def _manifest_symlink_out(tmp):
    folder = write_set(tmp / "set")
    other = tmp / "elsewhere.json"
    (folder / "frameset.json").rename(other)
    (folder / "frameset.json").symlink_to(other)
    return _load(folder)


def _paths_case(name, files, match="", *, expect=REFUSED, setup=None, check=None):
    """A frame set whose records name ``files``; ``setup(tmp, folder)`` adds links etc."""

    def build(tmp):
        other = write_set(tmp / "other_walker")  # another walker's valid frame set
        folder = write_set(tmp / "set", images={})
        for i in range(3):
            (folder / f"f{i}.png").write_bytes((other / f"f{i}.png").read_bytes())
        if setup is not None:
            setup(tmp, folder)
        resolved = [f.format(tmp=tmp) for f in files]
        frames = [{"light": f"L{i}", "file": f} for i, f in enumerate(resolved)]
        (folder / "frameset.json").write_text(json.dumps(frameset_doc(frames=frames)))
        return _load(folder)

    return Case(name, "paths", build, expect, match, check)


def _link(name, target):
    def setup(tmp, folder):
        (folder / name).symlink_to(Path(target.format(tmp=tmp)))

    return setup


def _paths_cases():
    return [
        _paths_case(
            "'..' to another walker", ["../other_walker/f0.png", "f1.png", "f2.png"], r"'\.\.'"
        ),
        _paths_case(
            "'../../..' deep", ["../../../../../../etc/hostname", "f1.png", "f2.png"], r"'\.\.'"
        ),
        _paths_case(
            "absolute path to another walker",
            ["{tmp}/other_walker/f0.png", "f1.png", "f2.png"],
            "absolute",
        ),
        _paths_case("absolute /etc/passwd", ["/etc/passwd", "f1.png", "f2.png"], "absolute"),
        _paths_case("absolute /dev/zero", ["/dev/zero", "f1.png", "f2.png"], "absolute"),
        *(
            _paths_case(
                f"symlink to {what}",
                ["link.png", "f1.png", "f2.png"],
                "outside",
                setup=_link("link.png", target),
            )
            for what, target in (
                ("another walker's image", "{tmp}/other_walker/f0.png"),
                ("/etc/passwd", "/etc/passwd"),
                ("/dev/zero", "/dev/zero"),
            )
        ),
        _paths_case(
            "symlink inside the folder",
            ["link.png", "f1.png", "f2.png"],
            expect=ACCEPTED,
            setup=_link("link.png", "{tmp}/set/f0.png"),
            check=_shape(8, 10),
        ),
        _paths_case(
            "symlink loop", ["a.png", "f1.png", "f2.png"], "resolved|not found", setup=_loop
        ),
        _paths_case(
            "file names a subfolder",
            ["sub", "f1.png", "f2.png"],
            "folder",
            setup=lambda tmp, folder: (folder / "sub").mkdir(),
        ),
        _paths_case(
            "file is a FIFO",
            ["fifo.png", "f1.png", "f2.png"],
            "regular file",
            setup=lambda tmp, folder: os.mkfifo(folder / "fifo.png"),
        ),
        _paths_case("file with a NUL", ["f0\x00.png", "f1.png", "f2.png"], "NUL"),
        _paths_case("file empty string", ["", "f1.png", "f2.png"], "non-empty"),
        _paths_case("file lone surrogate", ["\ud800.png", "f1.png", "f2.png"], "encodable"),
        _paths_case("two lights, one image", ["f0.png", "f0.png", "f2.png"], "already"),
        _paths_case(
            "subfolder path (valid)",
            ["sub/f0.png", "f1.png", "f2.png"],
            expect=ACCEPTED,
            setup=_subfolder,
            check=_shape(8, 10),
        ),
        Case("dark names a lit frame's image", "paths", _dark_is_lit, REFUSED, "already"),
    ]


def _loop(tmp, folder):
    (folder / "a.png").symlink_to(folder / "b.png")
    (folder / "b.png").symlink_to(folder / "a.png")


def _subfolder(tmp, folder):
    (folder / "sub").mkdir()
    (folder / "f0.png").rename(folder / "sub" / "f0.png")


def _dark_is_lit(tmp):
    doc = frameset_doc(dark={"file": "f0.png"})
    imgs = {f"f{i}.png": png(np.full((8, 10), 10 + i, np.uint8)) for i in range(3)}
    return _load(write_set(tmp / "set", imgs, doc))


def _images_cases():
    u8 = np.full((8, 10), 100, np.uint8)
    u16 = np.full((8, 10), 100, np.uint16)
    rgb = np.full((8, 10, 3), 100, np.uint8)
    return [
        image_case("PNG 20000x20000 of zeros (389 KB)", zero_png(20000, 20000), "megapixels"),
        image_case(
            "PNG header 65535x65535, tiny data", raw_png(65535, 65535, idat=b"x"), "megapixels"
        ),
        image_case("PNG header 2^31-1 x 1", raw_png(2**31 - 1, 1, idat=b"x"), "megapixels"),
        image_case("PNG header width 0", raw_png(0, 8, idat=b"x"), "empty image"),
        image_case("PNG bad IHDR checksum", raw_png(10, 8, crc_ok=False), "checksum"),
        image_case("PNG colour type 5 (invalid)", raw_png(10, 8, 8, 5), "invalid"),
        image_case("PNG truncated after IHDR", png(u8)[:40], "unreadable|truncated"),
        image_case("PNG truncated inside IHDR", png(u8)[:20], "truncated"),
        image_case("PNG wrong magic", b"\x88" + png(u8)[1:], "not a PNG"),
        image_case("zero-size file", b"", "empty"),
        image_case("random bytes", np.random.default_rng(0).bytes(1024), "not a PNG"),
        image_case("JPEG", _encode(u8, "jpg"), "not a PNG"),
        image_case("BMP", _encode(u8, "bmp"), "not a PNG"),
        image_case("colour PNG", png(rgb), "single-channel"),
        image_case(
            "grey+alpha PNG", raw_png(10, 8, 8, 4, zlib.compress(bytes(8 * 21))), "single-channel"
        ),
        image_case(
            "palette PNG", raw_png(10, 8, 8, 3, zlib.compress(bytes(8 * 11))), "single-channel"
        ),
        image_case(
            "1-bit grey PNG in an 8-bit set",
            raw_png(10, 8, 1, 0, zlib.compress(bytes(8 * 3))),
            "1-bit",
        ),
        image_case("16-bit PNG in an 8-bit set", png(u16), "8-bit integer"),
        image_case("8-bit PNG in a 12-bit set", png(u8), "16-bit integer", bit_depth=12),
        image_case("8-bit PNG in a 16-bit set", png(u8), "16-bit integer", bit_depth=16),
        image_case(
            "16-bit PNG over 12 bits in a 12-bit set",
            png(np.full((8, 10), 4096, np.uint16)),
            "codes above 4095",
            bit_depth=12,
        ),
        image_case(
            "16-bit PNG in a float set (bit_depth null)",
            png(u16),
            "float",
            bit_depth=None,
            ext="png",
        ),
        image_case(
            "float TIFF in a 12-bit set",
            _encode(np.full((8, 10), 0.5, np.float32), "tif"),
            "16-bit integer",
            bit_depth=12,
        ),
    ]


def _pgm_cases():
    """PGM and other Netpbm files: headers, sample counts, maximum values, bit depths."""
    u8 = np.full((8, 10), 100, np.uint8)
    u16 = np.full((8, 10), 100, np.uint16)
    rgb = np.full((8, 10, 3), 100, np.uint8)
    pgm = b"P5\n10 8\n255\n" + u8.tobytes()
    return [
        image_case(
            "PGM header 60000x60000, tiny data",
            b"P5\n60000 60000\n255\n" + bytes(10),
            "megapixels",
            ext="pgm",
        ),
        image_case("PGM truncated samples", pgm[:30], "truncated", ext="pgm"),
        image_case("PGM 50-digit width", b"P5\n" + b"9" * 50 + b" 8\n255\n", "digits", ext="pgm"),
        image_case("PGM maxval 0", b"P5\n10 8\n0\n" + u8.tobytes(), "maximum value", ext="pgm"),
        image_case(
            "PGM maxval 70000", b"P5\n10 8\n70000\n" + u16.tobytes(), "maximum value", ext="pgm"
        ),
        image_case(
            "PGM maxval 4095 in a 16-bit set",
            b"P5\n10 8\n4095\n" + u16.astype(">u2").tobytes(),
            "maximum value",
            bit_depth=16,
            ext="pgm",
        ),
        image_case(
            "PGM maxval 4095 in a 12-bit set (valid)",
            b"P5\n10 8\n4095\n" + u16.astype(">u2").tobytes(),
            expect=ACCEPTED,
            bit_depth=12,
            ext="pgm",
            check=_shape(8, 10),
        ),
        image_case(
            "PGM with a comment (valid)",
            b"P5\n# booth 3\n10 8\n255\n" + u8.tobytes(),
            expect=ACCEPTED,
            ext="pgm",
            check=_shape(8, 10),
        ),
        image_case(
            "ASCII PGM P2 (valid)",
            b"P2\n10 8\n255\n" + b" ".join([b"100"] * 80) + b"\n",
            expect=ACCEPTED,
            ext="pgm",
            check=_shape(8, 10),
        ),
        image_case(
            "PGM header garbage", b"P5\n10 x8\n255\n" + u8.tobytes(), "where a number", ext="pgm"
        ),
        image_case(
            "PPM colour P6", b"P6\n10 8\n255\n" + rgb.tobytes(), "single-channel", ext="pgm"
        ),
        image_case("PBM P4 in an 8-bit set", b"P4\n10 8\n" + bytes(16), "1-bit", ext="pgm"),
        image_case(
            "PAM P7",
            b"P7\nWIDTH 10\nHEIGHT 8\nDEPTH 1\nMAXVAL 255\nTUPLTYPE GRAYSCALE\nENDHDR\n"
            + u8.tobytes(),
            "not a PNG",
            ext="pgm",
        ),
        image_case(
            "PFM Pf (float)",
            b"Pf\n10 8\n-1.0\n" + np.ones(80, "<f4").tobytes(),
            "not a PNG",
            bit_depth=None,
            ext="tif",
        ),
    ]


def _tiff_cases():
    """TIFF files (and frame sets too large in all): directories, strips, tiles, samples."""
    u8 = np.full((8, 10), 100, np.uint8)
    return [
        image_case(
            "TIFF header 100000x100000, tiny data",
            tiff(100000, 100000, bytes(10)),
            "megapixels",
            ext="tif",
        ),
        image_case(
            "TIFF RowsPerStrip 2^28",
            tiff(10, 8, u8.tobytes(), {278: [2**28]}),
            "RowsPerStrip",
            ext="tif",
        ),
        image_case(
            "TIFF tile 16384x16384 on 10x8",
            tiff(10, 8, u8.tobytes(), {322: [16384], 323: [16384]}),
            "tile",
            ext="tif",
        ),
        image_case(
            "TIFF directory beyond the end",
            b"II*\x00" + struct.pack("<I", 10**9),
            "truncated",
            ext="tif",
        ),
        image_case(
            "TIFF directory of 65535 entries, truncated",
            b"II*\x00\x08\x00\x00\x00\xff\xff" + bytes(20),
            "invalid|truncated",
            ext="tif",
        ),
        image_case("TIFF without width", _tiff_no_width(u8), "width", ext="tif"),
        image_case(
            "TIFF int32 samples", _encode(np.full((8, 10), 7, np.int32), "tif"), "signed", ext="tif"
        ),
        image_case(
            "TIFF 2 samples per pixel",
            tiff(10, 8, bytes(160), {277: [2], 258: [8, 8]}),
            "single-channel",
            ext="tif",
        ),
        image_case(
            "TIFF big-endian 8-bit (valid)",
            tiff(10, 8, u8.tobytes(), big_endian=True),
            expect=ACCEPTED,
            ext="tif",
            check=_shape(8, 10),
        ),
        image_case(
            "BigTIFF header huge",
            b"II+\x00\x08\x00\x00\x00"
            + struct.pack("<Q", 16)
            + struct.pack("<Q", 2)
            + struct.pack("<HHQQ", 256, 16, 1, 10**6)
            + struct.pack("<HHQQ", 257, 16, 1, 10**6),
            "megapixels",
            ext="tif",
        ),
        image_case(
            "float TIFF in a float set (valid)",
            _encode(np.full((8, 10), 0.5, np.float32), "tif"),
            expect=ACCEPTED,
            bit_depth=None,
            ext="tif",
            check=_shape(8, 10),
        ),
        Case(
            "3 frames of 7000x7000 (147 MP in all)",
            "images",
            _three_big,
            REFUSED,
            "megapixels per frame set",
        ),
        Case("frames of another size than the rig", "images", _rig_mismatch, REFUSED, "rig"),
        Case("read_image: 20000x20000 PNG", "images", _read_image_bomb, REFUSED, "megapixels"),
    ]


def _tiff_no_width(u8):
    data = tiff(10, 8, u8.tobytes())
    return data.replace(struct.pack("<HH", 256, 3), struct.pack("<HH", 999, 3), 1)


def _three_big(tmp):
    big = zero_png(7000, 7000)
    return _load(write_set(tmp / "set", {f"f{i}.png": big for i in range(3)}))


def _rig_mismatch(tmp):
    from capture import default_rig

    return _load(write_set(tmp / "set"), rig=default_rig())


def _read_image_bomb(tmp):
    from capture import read_image

    (tmp / "bomb.png").write_bytes(zero_png(20000, 20000))
    return lambda: read_image(tmp / "bomb.png")


# --------------------------------------------------------------------------- manifests


def _manifest_case(
    name, text, match="", *, suffix=".csv", expect=REFUSED, setup=None, check=None, allow=None
):
    def build(tmp):
        data = tmp / "data"
        data.mkdir()
        (data / "w1").mkdir()
        (tmp / "shared").mkdir()
        if setup is not None:
            setup(tmp, data)
        path = data / f"manifest{suffix}"
        raw = text(tmp) if callable(text) else text
        path.write_bytes(raw if isinstance(raw, bytes) else raw.encode())
        from capture import read_manifest

        kwargs = {} if allow is None else {"allow_outside": tmp / allow}
        return lambda: read_manifest(path, **kwargs)

    return Case(name, "manifests", build, expect, match, check)


HEADER = "subject,session,path,truth\n"


def _entries(rows):
    return json.dumps({"entries": rows})


def _manifest_cases():
    one = [{"subject": "s1", "session": "0", "path": "w1"}]
    return [
        _manifest_case("CSV '../../etc'", HEADER + "s1,0,../../etc,\n", "outside"),
        _manifest_case(
            "CSV absolute path outside", lambda tmp: HEADER + f"s1,0,{tmp}/shared,\n", "outside"
        ),
        _manifest_case(
            "CSV absolute path outside, allow_outside=it",
            lambda tmp: HEADER + f"s1,0,{tmp}/shared,\n",
            expect=ACCEPTED,
            allow="shared",
            check=lambda e: len(e) == 1,
        ),
        _manifest_case("CSV truth outside", HEADER + "s1,0,w1,../../secret.npz\n", "outside"),
        _manifest_case(
            "CSV symlink leading outside",
            HEADER + "s1,0,link,\n",
            "outside",
            setup=lambda tmp, data: (data / "link").symlink_to(tmp / "shared"),
        ),
        _manifest_case(
            "CSV valid row",
            HEADER + "s1,0,w1,\n",
            expect=ACCEPTED,
            check=lambda e: e[0].path.name == "w1",
        ),
        _manifest_case(
            "CSV with UTF-8 BOM (spreadsheet export)",
            "\ufeff" + HEADER + "s1,0,w1,\n",
            expect=ACCEPTED,
            check=lambda e: e[0].subject == "s1",
        ),
        _manifest_case("CSV with a NUL byte", HEADER + "s1,0,w1\x00,\n", "NUL"),
        _manifest_case(
            "CSV field of 200000 characters", HEADER + "s1,0," + "a" * 200_000 + ",\n", "CSV"
        ),
        _manifest_case("CSV non-UTF-8", (HEADER + "s\xe9,0,w1,\n").encode("latin-1"), "UTF-8"),
        _manifest_case(
            "CSV subject with a control character", HEADER + "s\x1b[31m,0,w1,\n", "printable"
        ),
        _manifest_case("CSV without header", "s1,0,w1\n", "header"),
        _manifest_case("CSV of 20 MB", HEADER + "s1,0,w1,\n" * 2_300_000, "bytes"),
        _manifest_case(
            "CSV of 1,000,000 short rows (10 MB)", HEADER + "s,0,w1,\n" * 1_000_000, "rows"
        ),
        _manifest_case("JSON []", "[]", "entries", suffix=".json"),
        _manifest_case(
            "JSON 100000 [", "[" * 100_000 + "]" * 100_000, "nested too deeply", suffix=".json"
        ),
        _manifest_case(
            "JSON path a list",
            _entries([{"subject": "s1", "session": "0", "path": ["w1"]}]),
            "must be a string",
            suffix=".json",
        ),
        _manifest_case(
            "JSON subject an object",
            _entries([{"subject": {"a": 1}, "session": "0", "path": "w1"}]),
            "subject",
            suffix=".json",
        ),
        _manifest_case(
            "JSON subject NaN", _entries(one).replace('"s1"', "NaN"), "NaN", suffix=".json"
        ),
        _manifest_case(
            "JSON subject a number (valid)",
            _entries(one).replace('"s1"', "12"),
            expect=ACCEPTED,
            suffix=".json",
            check=lambda e: e[0].subject == "12",
        ),
        _manifest_case(
            "JSON path absolute /etc",
            _entries([{"subject": "s1", "session": "0", "path": "/etc"}]),
            "outside",
            suffix=".json",
        ),
        Case(
            "manifest is a FIFO", "manifests", _manifest_is_fifo, REFUSED, "regular file|not found"
        ),
    ]


def _manifest_is_fifo(tmp):
    from capture import read_manifest

    os.mkfifo(tmp / "m.csv")
    return lambda: read_manifest(tmp / "m.csv")


# --------------------------------------------------------------------------- rigs


def _rig_case(name, text, match="", *, suffix=".json"):
    def build(tmp):
        from capture import load_rig

        path = tmp / f"rig{suffix}"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        return lambda: load_rig(path)

    return Case(name, "rigs", build, REFUSED, match)


def _rig_json(**changes):
    from capture import default_rig

    doc = default_rig().to_dict()
    doc["camera"].update(changes)
    return json.dumps(doc)


RIG_TOML = """name = "t"
subject_distance_m = 2.0
[camera]
image_size = [{w}, 48]
focal_px = 100.0
principal_point = [{cx}, 24.0]
[[lights]]
id = "a"
position_m = [0.1, 0.1, 0.0]
[[lights]]
id = "b"
position_m = [-0.1, 0.1, 0.0]
[[lights]]
id = "c"
position_m = [0.0, -0.1, 0.0]
"""


def _rig_cases():
    return [
        _rig_case("rig JSON []", "[]", "object"),
        _rig_case("rig JSON 100000 [", "[" * 100_000, "nested too deeply|not valid"),
        _rig_case(
            "rig focal 1e999",
            _rig_json(focal_px=1).replace('"focal_px": 1', '"focal_px": 1e999'),
            "out of range",
        ),
        _rig_case("rig non-UTF-8", b'{"name": "r\xe9"}', "UTF-8"),
        _rig_case(
            "rig TOML image_size inf",
            RIG_TOML.format(w="inf", cx="32.0"),
            "image_size",
            suffix=".toml",
        ),
        _rig_case(
            "rig TOML principal point nan",
            RIG_TOML.format(w="64", cx="nan"),
            "principal_point",
            suffix=".toml",
        ),
        _rig_case(
            "rig TOML 100000 nested arrays",
            "a = " + "[" * 100_000 + "]" * 100_000,
            "nested too deeply",
            suffix=".toml",
        ),
        _rig_case("rig of 5 MB", '{"name": "r"}' + " " * 5_000_000, "bytes"),
        _rig_case(
            "rig light without position",
            _rig_json().replace('"lights": [', '"lights": [{"id": {}}, '),
            "position_m",
        ),
    ]


def all_cases() -> list[Case]:
    return (
        _frameset_json_cases()
        + _frameset_document_cases()
        + _paths_cases()
        + _images_cases()
        + _pgm_cases()
        + _tiff_cases()
        + _manifest_cases()
        + _rig_cases()
        + calibration_cases()
        + url_cases()
    )


def calibration_cases() -> list[Case]:
    from tests.hostile.corpus_calibration import calibration_cases as cases

    return cases()


def url_cases() -> list[Case]:
    from tests.hostile.corpus_urls import url_cases as cases

    return cases()


def main(argv=None) -> int:
    """Write every case to OUT/<number>_<group> (the loaders are not run)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m tests.hostile.corpus OUT", file=sys.stderr)
        return 2
    out = Path(argv[0])
    for i, case in enumerate(all_cases()):
        folder = out / f"{i:03d}_{case.group.replace('.', '_')}"
        folder.mkdir(parents=True)
        (folder / "CASE.txt").write_text(f"{case.name}\nexpect: {case.expect}\n")
        case.build(folder)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
