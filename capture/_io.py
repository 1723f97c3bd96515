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
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from capture._frameset import FrameSet, full_scale

FORMAT = "facebooth-frameset"
VERSION = 1
MANIFEST = "frameset.json"


def read_image(path, *, bit_depth: int | None = None) -> np.ndarray:
    """Read one single-channel frame as float32 linear values (full scale 1.0).

    Parameters
    ----------
    path : path-like
        PNG (8/16-bit), PGM/PPM or TIFF (8/16-bit or float32).
    bit_depth : int, optional
        Bit depth of the codes; default: the container's (8 or 16). Float images are
        returned as they are.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"frame image not found: {path}")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ValueError(f"frame image is unreadable (not a PNG, PGM or TIFF?): {path}")
    if image.ndim != 2:
        raise ValueError(
            f"frame image must be single-channel (grey); {path} has shape {image.shape}"
        )
    if image.dtype == np.uint8 or image.dtype == np.uint16:
        depth = bit_depth if bit_depth is not None else (8 if image.dtype == np.uint8 else 16)
        top = full_scale(depth)
        if int(image.max()) > top:
            raise ValueError(
                f"frame image {path} holds codes above {int(top)}, the maximum of {depth}-bit data"
            )
        return (image.astype(np.float32) / np.float32(top)).astype(np.float32)
    if image.dtype == np.float32 or image.dtype == np.float64:
        return image.astype(np.float32)
    raise ValueError(f"frame image {path} has unsupported dtype {image.dtype}")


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
            f"frame set folder already exists: {path} (pass overwrite=True to replace it)"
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
    if not isinstance(value, types):
        names = (
            types.__name__ if isinstance(types, type) else " or ".join(t.__name__ for t in types)
        )
        raise ValueError(f"{where}: {key!r} must be {names}; got {type(value).__name__}")
    return value


def load_frameset(path) -> FrameSet:
    """Read a frame set folder written by :func:`save_frameset` (or by a booth).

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
    if not manifest.is_file():
        raise FileNotFoundError(f"frame set folder {path} has no {MANIFEST}")
    try:
        doc = json.loads(manifest.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{manifest}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    where = str(manifest)
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: must hold a JSON object")
    if doc.get("format") != FORMAT:
        raise ValueError(f"{where}: 'format' must be {FORMAT!r}; got {doc.get('format')!r}")
    version = doc.get("version")
    if version != VERSION:
        raise ValueError(
            f"{where}: unsupported version {version!r} (this facebooth reads version {VERSION})"
        )
    bit_depth = doc.get("bit_depth")
    if bit_depth is not None and not isinstance(bit_depth, int):
        raise ValueError(f"{where}: 'bit_depth' must be an integer or null; got {bit_depth!r}")
    records = _require(doc, "frames", list, where)
    if not records:
        raise ValueError(f"{where}: 'frames' is empty")
    frames, ids, stamps, positions, directions = [], [], [], [], []
    for i, rec in enumerate(records):
        w = f"{where}: frames[{i}]"
        if not isinstance(rec, dict):
            raise ValueError(f"{w} must be an object")
        ids.append(_require(rec, "light", str, w))
        fname = _require(rec, "file", str, w)
        image = read_image(path / fname, bit_depth=bit_depth)
        if frames and image.shape != frames[0].shape:
            raise ValueError(
                f"frames differ in size: {fname} is {image.shape[1]}x{image.shape[0]}, "
                f"{records[0]['file']} is {frames[0].shape[1]}x{frames[0].shape[0]}"
            )
        frames.append(image)
        stamps.append(rec.get("timestamp"))
        positions.append(rec.get("position_m"))
        directions.append(rec.get("direction"))
    dark = None
    dark_ts = None
    dark_rec = doc.get("dark")
    if dark_rec is not None:
        if not isinstance(dark_rec, dict):
            raise ValueError(f"{where}: 'dark' must be an object or null")
        fname = _require(dark_rec, "file", str, f"{where}: dark")
        dark = read_image(path / fname, bit_depth=bit_depth)
        if dark.shape != frames[0].shape:
            raise ValueError(
                f"dark frame {fname} is {dark.shape[1]}x{dark.shape[0]}; the frames are "
                f"{frames[0].shape[1]}x{frames[0].shape[0]}"
            )
        dark_ts = dark_rec.get("timestamp")

    def _all_or_none(values, name):
        if all(v is None for v in values):
            return None
        if any(v is None for v in values):
            raise ValueError(f"{where}: '{name}' is given for some frames but not all")
        return np.asarray(values, dtype=np.float64)

    meta = doc.get("meta", {})
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: 'meta' must be an object")
    rig = doc.get("rig", "unknown")
    if not isinstance(rig, str):
        raise ValueError(f"{where}: 'rig' must be a string")
    return FrameSet(
        frames=np.stack(frames),
        light_ids=tuple(ids),
        rig=rig,
        dark=dark,
        light_positions=_all_or_none(positions, "position_m"),
        light_directions=_all_or_none(directions, "direction"),
        timestamps=_all_or_none(stamps, "timestamp"),
        dark_timestamp=dark_ts,
        exposure_s=doc.get("exposure_s"),
        bit_depth=bit_depth,
        meta=meta,
    )
