"""Frame sets on disk: a folder with ``frameset.json`` and one image per frame.

Layout::

    walker/
        frameset.json     # {"format": "facebooth-frameset", "version": 1, "rig": ..., "frames": [...], ...}
        L1.png ...        # one image per lit frame: PNG (8/16-bit), PGM or TIFF
        dark.png          # the dark frame, optional

Integer frames of bit depth ``b`` hold codes ``0 .. 2**b - 1`` (a 12-bit frame in a
16-bit PNG holds codes up to 4095) and load as ``code / (2**b - 1)``; float frames are
32-bit float TIFFs and load unchanged. Saving a loaded frame set writes the same codes,
so a load/save round trip is exact.

A frame set may come from anywhere (an inbox, another machine), so loading trusts nothing
in it: ``frameset.json`` is read only up to :data:`MAX_MANIFEST_BYTES` and must be a JSON
object of the keys above; every image path stays inside the folder; every image's header
(size, channels, sample type) is read and checked before any image is decoded. Each
refusal is a one-line ``ValueError`` (or ``FileNotFoundError``) naming the file.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from capture._frameset import SUPPORTED_BIT_DEPTHS, FrameSet, full_scale
from capture._imageheader import MAX_IMAGE_BYTES, ImageHeader, read_header
from capture._untrusted import (
    check_text,
    inside,
    open_regular,
    parse_json,
    read_bounded,
    read_fd,
)

FORMAT = "facebooth-frameset"
VERSION = 1
MANIFEST = "frameset.json"

MAX_MANIFEST_BYTES = 1024 * 1024
"""Largest ``frameset.json`` read: 1 MiB."""

MAX_FRAMES = 256
"""Most lit frames in one frame set."""

MAX_FRAMESET_PIXELS = 100_000_000
"""Most pixels of one frame set, all frames and the dark frame together (they load as
float32: 400 MB)."""

_TOP_KEYS = ("format", "version", "rig", "bit_depth", "exposure_s", "frames", "dark", "meta")
_FRAME_KEYS = ("light", "file", "timestamp", "position_m", "direction")
_DARK_KEYS = ("file", "timestamp")


def read_image(path, *, bit_depth: int | None = None) -> np.ndarray:
    """Read one single-channel frame as float32 linear values (full scale 1.0).

    The header is read first: a file that is not a grey PNG, PGM or TIFF, or larger than
    :data:`MAX_IMAGE_PIXELS`, is refused before any pixel is decoded.

    Parameters
    ----------
    path : path-like
        PNG (8/16-bit), PGM or TIFF (8/16-bit or float32).
    bit_depth : int, optional
        Bit depth of the codes; the file must then be an 8-bit image (``bit_depth`` up to
        8) or a 16-bit one (above 8), and hold no code above ``2**bit_depth - 1``.
        Default: the container's (8 or 16). Float images are returned as they are.

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    ValueError
        The file is not a grey image of a supported kind, too large, truncated, or holds
        codes above its bit depth.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"frame image not found: {path}")
    with _opened(path, path, follow=True) as (fd, header):
        _check_samples(header, path, bit_depth, float_when_undeclared=False)
        return _decode(fd, path, header, bit_depth)


@contextlib.contextmanager
def _opened(path: Path, shown: Path, *, follow: bool):
    """The open descriptor of the image ``path`` and its header, closed on exit; ``shown``
    names the image in messages."""
    fd = open_regular(path, "frame image", follow=follow)
    try:
        size = os.fstat(fd).st_size
        if size > MAX_IMAGE_BYTES:
            raise ValueError(
                f"frame image {shown} is {size} bytes; at most {MAX_IMAGE_BYTES} bytes are read"
            )
        header = read_header(lambda offset, n: os.pread(fd, n, offset), size, shown)
        yield fd, header
    finally:
        os.close(fd)


def _check_samples(header: ImageHeader, path, bit_depth, *, float_when_undeclared) -> None:
    """Refuse a header whose samples do not match ``bit_depth`` (None: float frames when
    ``float_when_undeclared``, else any supported type)."""
    if header.channels != 1:
        raise ValueError(
            f"frame image must be single-channel (grey); {path} is {header.describe()}"
        )
    dtype = header.dtype
    if dtype is None:
        raise ValueError(
            f"frame image {path} is {header.describe()}; frames must be 8- or 16-bit "
            "integer images, or 32-bit float TIFFs"
        )
    if bit_depth is None:
        if float_when_undeclared and dtype.kind != "f":
            raise ValueError(
                f"frame image {path} is {header.describe()}, but the frame set declares float "
                "frames (bit_depth null, stored as float TIFFs); declare its bit_depth"
            )
        return
    container = 8 if bit_depth <= 8 else 16
    if dtype != np.dtype(np.uint8 if container == 8 else np.uint16):
        raise ValueError(
            f"frame image {path} is {header.describe()}; {bit_depth}-bit frames must be "
            f"stored as {container}-bit integer images"
        )
    top = 2**bit_depth - 1
    if header.maxval is not None and header.maxval not in (255, 65535, top):
        raise ValueError(
            f"frame image {path} declares a maximum value of {header.maxval}; "
            f"{bit_depth}-bit frames hold codes up to {top}"
        )


def _reader(data: bytes):
    return lambda offset, n: data[offset : offset + n]


def _decode(fd: int, path: Path, header: ImageHeader, bit_depth, out=None) -> np.ndarray:
    """Decode the open image whose header was checked, as float32 (into ``out`` if given)."""
    raw = read_fd(fd, MAX_IMAGE_BYTES, path, "frame image")
    if read_header(_reader(raw), len(raw), path) != header:
        raise ValueError(f"frame image {path} changed while it was read")
    try:
        image = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:
        reason = str(exc).strip().splitlines()[-1].strip()
        raise ValueError(f"frame image is unreadable: {path} ({reason})") from None
    del raw
    if image is None:
        raise ValueError(f"frame image is unreadable (truncated or corrupt?): {path}")
    if image.shape != (header.height, header.width) or image.dtype != header.dtype:
        raise ValueError(
            f"frame image {path} decodes to {image.dtype} of shape {image.shape}, "
            f"not the {header.describe()} its header says"
        )
    if image.dtype == np.uint8 or image.dtype == np.uint16:
        depth = bit_depth if bit_depth is not None else (8 if image.dtype == np.uint8 else 16)
        top = full_scale(depth)
        if int(image.max()) > top:
            raise ValueError(
                f"frame image {path} holds codes above {int(top)}, the maximum of {depth}-bit data"
            )
        values = (image.astype(np.float32) / np.float32(top)).astype(np.float32)
    else:
        values = image.astype(np.float32)
    if out is None:
        return values
    out[...] = values
    return out


def _encode(frame: np.ndarray, bit_depth: int | None) -> np.ndarray:
    if bit_depth is None:
        return frame.astype(np.float32)
    top = full_scale(bit_depth)
    codes = np.rint(frame.astype(np.float64) * top)
    if codes.min() < 0 or codes.max() > top:
        raise ValueError(f"frame values must lie in [0, 1] to be saved at {bit_depth} bits")
    return codes.astype(np.uint8 if bit_depth <= 8 else np.uint16)


def _write_image(path: Path, array: np.ndarray) -> None:
    ok = cv2.imwrite(str(path), array)
    if not ok:
        raise OSError(f"could not write frame image {path}")


def save_frameset(frameset: FrameSet, path, *, overwrite: bool = False) -> Path:
    """Write ``frameset`` as a folder; the folder appears complete or not at all.

    Integer frame sets are written as PNGs (8-bit container up to 8 bits, 16-bit above);
    float frame sets as 32-bit float TIFFs.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(
            f"frame set folder already exists: {path} (not replaced: remove it or choose another)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = ".tif" if frameset.bit_depth is None else ".png"
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        records = []
        for i, (lid, frame) in enumerate(zip(frameset.light_ids, frameset.frames, strict=True)):
            fname = f"{_safe(lid)}{suffix}"
            _write_image(tmp / fname, _encode(frame, frameset.bit_depth))
            rec = {"light": lid, "file": fname}
            if frameset.timestamps is not None:
                rec["timestamp"] = float(frameset.timestamps[i])
            if frameset.light_positions is not None:
                rec["position_m"] = [float(v) for v in frameset.light_positions[i]]
            if frameset.light_directions is not None:
                rec["direction"] = [float(v) for v in frameset.light_directions[i]]
            records.append(rec)
        dark = None
        if frameset.dark is not None:
            dark = {"file": f"dark{suffix}"}
            if frameset.dark_timestamp is not None:
                dark["timestamp"] = float(frameset.dark_timestamp)
            _write_image(tmp / dark["file"], _encode(frameset.dark, frameset.bit_depth))
        doc = {
            "format": FORMAT,
            "version": VERSION,
            "rig": frameset.rig,
            "bit_depth": frameset.bit_depth,
            "exposure_s": frameset.exposure_s,
            "frames": records,
            "dark": dark,
            "meta": frameset.meta,
        }
        (tmp / MANIFEST).write_text(json.dumps(doc, indent=2))
        if path.exists():
            shutil.rmtree(path)
        tmp.replace(path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _safe(light_id: str) -> str:
    keep = "".join(c if c.isalnum() or c in "-_" else "_" for c in light_id)
    return keep or "light"


def _require(doc: dict, key: str, types, where: str):
    if key not in doc:
        raise ValueError(f"{where}: missing key {key!r}")
    value = doc[key]
    if not isinstance(value, types) or isinstance(value, bool):
        names = (
            types.__name__ if isinstance(types, type) else " or ".join(t.__name__ for t in types)
        )
        raise ValueError(f"{where}: {key!r} must be {names}; got {type(value).__name__}")
    return value


def _known_keys(doc: dict, allowed, where: str) -> None:
    unknown = sorted(set(doc) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown} (expected some of {list(allowed)})")


def _number(value, where: str) -> float | None:
    """A finite JSON number, or None for null/absent."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{where} must be a number; got {type(value).__name__}")
    return float(value)


def _vector(value, where: str) -> list[float] | None:
    if value is None:
        return None
    if not isinstance(value, list) or len(value) != 3:
        raise ValueError(f"{where} must be a list of 3 numbers; got {value!r:.60}")
    return [_number(v, f"{where}[{k}]") for k, v in enumerate(value)]


def _parse_document(doc, where: str) -> dict:
    """Check ``frameset.json``'s keys and types; the frame records as tuples."""
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: must hold a JSON object; got a JSON {type(doc).__name__}")
    if doc.get("format") != FORMAT:
        raise ValueError(f"{where}: 'format' must be {FORMAT!r}; got {doc.get('format')!r:.60}")
    version = doc.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version != VERSION:
        raise ValueError(
            f"{where}: unsupported version {version!r:.60} (this facebooth reads version {VERSION})"
        )
    _known_keys(doc, _TOP_KEYS, where)
    bit_depth = doc.get("bit_depth")
    if bit_depth is not None and (
        isinstance(bit_depth, bool) or bit_depth not in SUPPORTED_BIT_DEPTHS
    ):
        raise ValueError(
            f"{where}: 'bit_depth' must be one of {SUPPORTED_BIT_DEPTHS} or null; "
            f"got {bit_depth!r:.60}"
        )
    exposure = _number(doc.get("exposure_s"), f"{where}: 'exposure_s'")
    if exposure is not None and not exposure > 0:
        raise ValueError(f"{where}: 'exposure_s' must be positive; got {exposure!r}")
    records = _require(doc, "frames", list, where)
    if not records:
        raise ValueError(f"{where}: 'frames' is empty")
    if len(records) > MAX_FRAMES:
        raise ValueError(f"{where}: 'frames' lists {len(records)} frames; at most {MAX_FRAMES}")
    frames = []
    for i, rec in enumerate(records):
        w = f"{where}: frames[{i}]"
        if not isinstance(rec, dict):
            raise ValueError(f"{w} must be an object; got {type(rec).__name__}")
        _known_keys(rec, _FRAME_KEYS, w)
        light = check_text(_require(rec, "light", str, w), f"{w} 'light'", max_length=64)
        frames.append(
            (
                light,
                _require(rec, "file", str, w),
                _number(rec.get("timestamp"), f"{w} 'timestamp'"),
                _vector(rec.get("position_m"), f"{w} 'position_m'"),
                _vector(rec.get("direction"), f"{w} 'direction'"),
            )
        )
    if len(frames) < 3:
        raise ValueError(
            f"{where}: 'frames' must hold at least 3 lit frames for photometric stereo; "
            f"got {len(frames)}"
        )
    ids = [f[0] for f in frames]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"{where}: light ids must be unique; {dup} appear more than once")
    dark = doc.get("dark")
    if dark is not None:
        if not isinstance(dark, dict):
            raise ValueError(f"{where}: 'dark' must be an object or null")
        _known_keys(dark, _DARK_KEYS, f"{where}: dark")
        dark = (
            _require(dark, "file", str, f"{where}: dark"),
            _number(dark.get("timestamp"), f"{where}: dark 'timestamp'"),
        )
    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: 'meta' must be an object")
    rig = doc.get("rig", "unknown")
    if not isinstance(rig, str):
        raise ValueError(f"{where}: 'rig' must be a string")
    check_text(rig, f"{where}: 'rig'")
    return {
        "bit_depth": bit_depth,
        "exposure_s": doc.get("exposure_s"),
        "frames": frames,
        "dark": dark,
        "meta": meta,
        "rig": rig,
    }


def load_frameset(path, *, rig=None) -> FrameSet:
    """Read a frame set folder written by :func:`save_frameset` (or by a booth).

    Nothing is decoded before ``frameset.json`` has been checked (at most
    :data:`MAX_MANIFEST_BYTES`, a JSON object with the expected keys and types) and every
    image's header read: each must be a grey image inside the folder (no absolute path, no
    ``..``, no symbolic link leading out), of the declared bit depth (a 12-bit set is
    stored as 16-bit images, an 8-bit set as 8-bit ones, a set without a bit depth as float
    TIFFs), all of one size, that of ``rig`` when given, within :data:`MAX_IMAGE_PIXELS`
    each and :data:`MAX_FRAMESET_PIXELS` together.

    Parameters
    ----------
    path : path-like
        The frame set folder.
    rig : Rig, optional
        The rig that took the frames; when given, every image must be of its
        ``image_size``.

    Raises
    ------
    FileNotFoundError
        The folder, its ``frameset.json`` or a frame image is missing.
    ValueError
        The JSON is malformed or a frame is unreadable, of another size, or invalid.
    """
    path = Path(path)
    manifest = path / MANIFEST
    if not path.is_dir():
        raise FileNotFoundError(f"frame set folder not found: {path}")
    if not (manifest.exists() or manifest.is_symlink()):
        raise FileNotFoundError(f"frame set folder {path} has no {MANIFEST}")
    where = str(manifest)
    folder = path.resolve()
    real = inside(folder, MANIFEST, "frame set manifest", where)
    doc = _parse_document(
        parse_json(
            read_bounded(real, MAX_MANIFEST_BYTES, "frame set manifest", follow=False), where
        ),
        where,
    )
    bit_depth = doc["bit_depth"]
    files = [(f"frames[{i}]", rec[1]) for i, rec in enumerate(doc["frames"])]
    if doc["dark"] is not None:
        files.append(("dark", doc["dark"][0]))
    with contextlib.ExitStack() as stack:
        opened, seen = [], {}
        for label, fname in files:
            image_path = inside(folder, fname, "frame image", f"{where}: {label} 'file'")
            if image_path in seen:
                raise ValueError(
                    f"{where}: {label} names {fname!r}, the image of {seen[image_path]} already"
                )
            seen[image_path] = label
            shown = path / fname
            fd, header = stack.enter_context(_opened(image_path, shown, follow=False))
            _check_samples(header, shown, bit_depth, float_when_undeclared=True)
            _check_size(header, shown, label, opened, files, rig)
            opened.append((fd, shown, header))
        height, width = opened[0][2].height, opened[0][2].width
        if len(opened) * height * width > MAX_FRAMESET_PIXELS:
            raise ValueError(
                f"{where}: {len(opened)} images of {width}x{height} pixels exceed the limit of "
                f"{MAX_FRAMESET_PIXELS / 1e6:g} megapixels per frame set"
            )
        n = len(doc["frames"])
        frames = np.empty((n, height, width), dtype=np.float32)
        for i, (fd, shown, header) in enumerate(opened[:n]):
            _decode(fd, shown, header, bit_depth, out=frames[i])
        dark = None
        if doc["dark"] is not None:
            fd, shown, header = opened[n]
            dark = _decode(fd, shown, header, bit_depth)
    dark_ts = doc["dark"][1] if doc["dark"] is not None else None

    def _all_or_none(values, name):
        if all(v is None for v in values):
            return None
        if any(v is None for v in values):
            raise ValueError(f"{where}: '{name}' is given for some frames but not all")
        return np.asarray(values, dtype=np.float64)

    records = doc["frames"]
    return FrameSet(
        frames=frames,
        light_ids=tuple(r[0] for r in records),
        rig=doc["rig"],
        dark=dark,
        light_positions=_all_or_none([r[3] for r in records], "position_m"),
        light_directions=_all_or_none([r[4] for r in records], "direction"),
        timestamps=_all_or_none([r[2] for r in records], "timestamp"),
        dark_timestamp=dark_ts,
        exposure_s=doc["exposure_s"],
        bit_depth=bit_depth,
        meta=doc["meta"],
    )


def _check_size(header: ImageHeader, shown: Path, label: str, opened, files, rig) -> None:
    """Refuse an image of another size than the rig's or the first frame's."""
    size = (header.width, header.height)
    if rig is not None and size != tuple(rig.image_size):
        raise ValueError(
            f"frame image {shown} is {size[0]}x{size[1]} pixels; rig {rig.name!r} takes "
            f"{rig.image_size[0]}x{rig.image_size[1]}"
        )
    if not opened:
        return
    first = opened[0][2]
    if size != (first.width, first.height):
        if label == "dark":
            raise ValueError(
                f"dark frame {files[-1][1]} is {size[0]}x{size[1]}; the frames are "
                f"{first.width}x{first.height}"
            )
        raise ValueError(
            f"frames differ in size: {files[len(opened)][1]} is {size[0]}x{size[1]}, "
            f"{files[0][1]} is {first.width}x{first.height}"
        )
