"""EBPS calibrations on disk: a folder with ``calibration.json`` (metadata) and ``arrays.npz``.

Layout::

    cal/
        calibration.json   # {"format": "facebooth-calibration", "version": 1, "rig": ..., "degree": ...,
                           #  "n_lights": ..., "light_ids": [...], "residuals": [...], "created": ..., ...}
        arrays.npz         # coefficients (n_lights, n_basis), table_normals (N, 3), table_signatures (N, n_lights)
        virtual/           # virtual reference images (written by ``facebooth calibrate``)

Loading checks the format, the array shapes (the ``Calibration`` validates itself), that
every figure is finite (:func:`check_figures`) and, when asked, the rig and the light count
of the frames it is meant for.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from reconstruct import Calibration

FORMAT = "facebooth-calibration"
VERSION = 1
META = "calibration.json"
ARRAYS = "arrays.npz"


FIGURES = ("residuals", "coefficients", "table_normals", "table_signatures")
"""The numbers of a calibration that must all be finite."""


def check_figures(calibration: Calibration, where: str) -> None:
    """Refuse a calibration with a NaN or infinite figure, or a negative fit residual.

    A NaN residual means a light's shading fit failed; such a calibration would give
    normals without saying so. The message names ``where`` (the file or the gallery
    row), the figure and the light.

    Raises
    ------
    ValueError
        One line naming the figure, its first bad element and what it holds.
    """
    lights = tuple(calibration.light_ids)
    for name in FIGURES:
        values = np.asarray(getattr(calibration, name), dtype=np.float64)
        bad = ~np.isfinite(values)
        if name == "residuals":
            bad |= np.isfinite(values) & (values < 0)
        if not bad.any():
            continue
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        index = ", ".join(str(i) for i in first)
        light = ""
        if name in ("residuals", "coefficients") and first[0] < len(lights):
            light = f" (light {lights[first[0]]!r})"
        elif name == "table_signatures" and first[-1] < len(lights):
            light = f" (light {lights[first[-1]]!r})"
        expected = "finite and at least 0" if name == "residuals" else "finite"
        raise ValueError(
            f"{where}: {name}[{index}]{light} is {float(values[first])}; every value must be "
            f"{expected} ({int(bad.sum())} of {values.size} are not): recalibrate the rig"
        )


def save_calibration(calibration: Calibration, path, *, overwrite: bool = False) -> Path:
    """Write ``calibration`` to the folder ``path`` (created; refused if it holds one).

    A calibration with a NaN or infinite figure is refused before anything is written.
    """
    if not isinstance(calibration, Calibration):
        raise ValueError(f"calibration must be a Calibration; got {type(calibration).__name__}")
    path = Path(path)
    check_figures(calibration, f"calibration for {path}")
    if (path / META).exists() and not overwrite:
        raise FileExistsError(f"{path} already holds a calibration (not replaced)")
    path.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT,
        "version": VERSION,
        "rig": calibration.rig,
        "degree": calibration.degree,
        "n_lights": calibration.n_lights,
        "n_basis": int(calibration.coefficients.shape[1]),
        "table_size": int(calibration.table_normals.shape[0]),
        "light_ids": list(calibration.light_ids),
        "residuals": [float(r) for r in calibration.residuals],
        "created": calibration.created,
        "sphere": calibration.sphere,
        "meta": calibration.meta,
    }
    with tempfile.NamedTemporaryFile(dir=path, suffix=".npz", delete=False) as tmp:
        np.savez(
            tmp,
            coefficients=calibration.coefficients,
            table_normals=calibration.table_normals,
            table_signatures=calibration.table_signatures,
        )
    Path(tmp.name).replace(path / ARRAYS)
    (path / META).write_text(json.dumps(meta, indent=2))
    return path


def load_calibration(path, *, rig=None, n_lights=None, light_ids=None) -> Calibration:
    """Read a calibration folder; refuse one made for another rig or light count.

    The folder may come from another machine or an inbox: its two files must be regular
    files inside it (a symbolic link may not lead out), ``calibration.json`` is read up to
    :data:`MAX_META_BYTES` and every array's size is read from its header and bounded by
    :data:`MAX_ARRAY_BYTES` before it is read.

    Parameters
    ----------
    path : path-like
        The folder written by :func:`save_calibration`.
    rig : str, optional
        Name of the rig the frames come from.
    n_lights : int, optional
        Number of lit frames they hold.
    light_ids : sequence of str, optional
        Their light identifiers, in order.

    Raises
    ------
    FileNotFoundError
        The folder or one of its files is missing.
    ValueError
        The files are malformed, a figure is NaN or infinite (:func:`check_figures`), the
        table is not of unit vectors (:func:`check_table`), or the calibration was made
        for other frames. One line naming the file.
    """
    path = Path(path)
    folder = _folder(path)
    meta_file = _member(folder, path, META, f"no calibration at {path} (missing {META})")
    meta = _read_meta(meta_file)
    arrays_file = _member(folder, path, ARRAYS, f"calibration {path} is missing {ARRAYS}")
    arrays = _read_arrays(arrays_file)
    fields = _fields(meta, meta_file)
    try:
        cal = Calibration(**fields, **arrays)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"calibration {path}: {exc}") from None
    check_figures(cal, f"calibration {path}")
    check_table(cal, f"calibration {path}")
    declared = {
        "n_lights": cal.n_lights,
        "n_basis": cal.coefficients.shape[1],
        "table_size": cal.table_normals.shape[0],
    }
    for key, held in declared.items():
        value = meta.get(key)
        if value is not None and (isinstance(value, bool) or value != held):
            raise ValueError(f"{meta_file} says {key} {value!r} but its arrays hold {held}")
    try:
        cal.check_compatible(rig=rig, n_lights=n_lights, light_ids=light_ids)
    except ValueError as exc:
        raise ValueError(f"calibration {path}: {exc}") from None
    return cal


MAX_META_BYTES = 1 << 20
"""Largest ``calibration.json`` read: the saver writes about 1 kB (a million bytes leave
room for any ``meta`` a booth keeps, and bound what a hostile file costs)."""

MAX_ARRAY_BYTES = 1 << 28
"""Largest total size of the arrays read from ``arrays.npz`` (256 MiB): a table of 10^6
normals for 8 lights is 88 MB, 100 times the default table; the loader's float64 copies
of that bound stay within the 1 GB a hostile input may cost."""

_ARRAY_NAMES = ("coefficients", "table_normals", "table_signatures")

UNIT_TOLERANCE = 1e-6
"""How far a table normal's or signature's length may be from 1: the saver writes unit
float64 vectors (off by about 1e-16); a length off by more was not made by it."""


def check_table(calibration: Calibration, where: str) -> None:
    """Refuse a table whose normals or signatures are not unit vectors, or normals facing
    away from the camera (z <= 0), or an empty table.

    Raises
    ------
    ValueError
        One line naming the array, its first bad row and what it holds.
    """
    normals, signatures = calibration.table_normals, calibration.table_signatures
    if normals.shape[0] == 0:
        raise ValueError(f"{where}: table_normals is empty; the table needs at least one normal")
    for name, values in (("table_normals", normals), ("table_signatures", signatures)):
        length = np.linalg.norm(values, axis=1)
        bad = np.flatnonzero(np.abs(length - 1) > UNIT_TOLERANCE)
        if bad.size:
            raise ValueError(
                f"{where}: {name}[{bad[0]}] has length {length[bad[0]]:.6g}; every row must be "
                f"a unit vector ({bad.size} of {len(length)} are not): recalibrate the rig"
            )
    away = np.flatnonzero(normals[:, 2] <= 0)
    if away.size:
        raise ValueError(
            f"{where}: table_normals[{away[0]}] has z = {normals[away[0], 2]:.6g}; the table's "
            f"normals face the camera (z > 0) ({away.size} of {len(normals)} do not)"
        )


def _folder(path: Path) -> Path:
    if path.is_dir():
        return path.resolve()
    if path.exists() or path.is_symlink():
        raise ValueError(
            f"calibration {path} must be a folder (as `facebooth calibrate --out` writes it)"
        )
    raise FileNotFoundError(f"no calibration at {path} (no such folder)")


def _member(folder: Path, path: Path, name: str, missing: str) -> Path:
    """The file ``name`` of the calibration folder: inside it, and a regular file."""
    from capture._untrusted import inside

    try:
        real = inside(folder, name, name, f"calibration {path}")
    except FileNotFoundError:
        raise FileNotFoundError(missing) from None
    if not real.is_file():
        kind = "a folder" if real.is_dir() else "not a regular file"
        raise ValueError(f"{path / name} must be a regular file; it is {kind}")
    return real


class _Refused(Exception):
    pass


def _pairs(pairs):
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise _Refused(f"duplicate keys {sorted({k for k in keys if keys.count(k) > 1})}")
    return dict(pairs)


def _bounded_int(text):
    if len(text.lstrip("-")) > 20:  # 2**64 has 20 digits; longer ones are no count of ours
        raise _Refused(f"an integer of {len(text)} digits is too large")
    return int(text)


def _read_meta(meta_file: Path) -> dict:
    """``calibration.json`` as a dict: bounded, UTF-8, no duplicate keys, bounded depth.

    NaN and infinities are read (as Python's json writes them): :func:`check_figures`
    then says which figure of which light holds one.
    """
    from capture._untrusted import MAX_JSON_DEPTH, json_depth, read_bounded

    raw = read_bounded(meta_file, MAX_META_BYTES, "calibration metadata")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{meta_file}: not UTF-8 text (invalid byte at offset {exc.start})"
        ) from None
    deep = f"{meta_file}: JSON nested too deeply (at most {MAX_JSON_DEPTH} levels are read)"
    try:
        meta = json.loads(text, object_pairs_hook=_pairs, parse_int=_bounded_int)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_file} is not valid JSON: {exc}") from None
    except _Refused as exc:
        raise ValueError(f"{meta_file} is not valid JSON for facebooth ({exc})") from None
    except RecursionError:
        raise ValueError(deep) from None
    if json_depth(meta) > MAX_JSON_DEPTH:
        raise ValueError(deep)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{meta_file} is not a facebooth calibration")
    version = meta.get("version")
    if type(version) is not int or version != VERSION:
        raise ValueError(
            f"{meta_file} has calibration format version {version!r}; "
            f"this facebooth reads version {VERSION}"
        )
    return meta


def _fields(meta: dict, meta_file: Path) -> dict:
    """The :class:`Calibration` fields of the metadata, each of the type it must have."""
    from capture._untrusted import check_text

    for key in ("rig", "degree", "residuals", "created"):
        if key not in meta:
            raise ValueError(f"{meta_file} lacks {key!r}")
    where = f"{meta_file}: '{{}}'"
    degree = meta["degree"]
    if type(degree) is not int:
        raise ValueError(f"{where.format('degree')} must be an integer; got {degree!r:.40}")
    ids = meta.get("light_ids", [])
    if not isinstance(ids, list):
        raise ValueError(f"{where.format('light_ids')} must be a list of strings; got {ids!r:.40}")
    ids = tuple(check_text(i, f"{where.format('light_ids')} entry") for i in ids)
    if len(set(ids)) != len(ids):
        raise ValueError(f"{where.format('light_ids')} must be unique; got {list(ids)}")
    for key in ("sphere", "meta"):
        if not isinstance(meta.get(key, {}), dict):
            raise ValueError(f"{where.format(key)} must be an object; got {meta[key]!r:.40}")
    created = meta["created"]
    if not isinstance(created, str) or not created:
        raise ValueError(f"{where.format('created')} must be a non-empty ISO-8601 string")
    return {
        "rig": check_text(meta["rig"], where.format("rig")),
        "degree": degree,
        "residuals": _numbers(meta["residuals"], where.format("residuals")),
        "created": created,
        "light_ids": ids,
        "sphere": dict(meta.get("sphere", {})),
        "meta": dict(meta.get("meta", {})),
    }


def _read_arrays(arrays_file: Path) -> dict[str, np.ndarray]:
    """The three arrays of ``arrays.npz``, each checked from its header before it is read.

    ``numpy.load`` would allocate what a header claims (a table of 10^9 normals) and
    inflate what a member holds before looking, and its errors do not name the file: the
    archive is read here with :mod:`zipfile` and each ``.npy`` header by NumPy's own
    header reader, its dtype (real numbers, no objects), shape and size checked first.
    """
    import zipfile

    from capture._untrusted import open_regular

    fd = open_regular(arrays_file, "calibration arrays")
    with os.fdopen(fd, "rb") as f:
        try:
            archive = zipfile.ZipFile(f)
        except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, ValueError) as exc:
            raise ValueError(f"{arrays_file} is not a NumPy .npz archive ({exc})") from None
        with archive:
            names = set(archive.namelist())
            missing = [k for k in _ARRAY_NAMES if f"{k}.npy" not in names]
            if missing:
                raise ValueError(f"{arrays_file} lacks arrays {missing}")
            infos = {k: archive.getinfo(f"{k}.npy") for k in _ARRAY_NAMES}
            total = sum(i.file_size for i in infos.values())
            if total > MAX_ARRAY_BYTES:
                raise ValueError(
                    f"{arrays_file} holds {total} bytes of arrays; at most {MAX_ARRAY_BYTES} "
                    "are read"
                )
            return {k: _read_member(archive, infos[k], f"{arrays_file}: {k}") for k in _ARRAY_NAMES}


def _read_member(archive, info, where: str) -> np.ndarray:
    import tokenize
    import zipfile

    from numpy.lib import format as npy

    try:
        with archive.open(info) as member:
            version = npy.read_magic(member)
            if version == (1, 0):
                shape, fortran, dtype = npy.read_array_header_1_0(member)
            elif version == (2, 0):
                shape, fortran, dtype = npy.read_array_header_2_0(member)
            else:
                raise ValueError(f"NumPy format version {version} is not read")
            if dtype.hasobject or dtype.fields is not None or dtype.kind not in "fiu":
                raise ValueError(f"must hold real numbers; its dtype is {dtype}")
            if any(n < 0 for n in shape):
                raise ValueError(f"has a negative dimension in its shape {shape}")
            size = int(np.prod(shape, dtype=object)) * dtype.itemsize
            held = info.file_size - member.tell()
            if size != held:
                raise ValueError(
                    f"its header says shape {shape} ({size} bytes) but it holds {held}"
                )
            data = member.read()
    except (zipfile.BadZipFile, EOFError, SyntaxError, tokenize.TokenError, OSError) as exc:
        raise ValueError(f"{where} is damaged or not a NumPy array ({exc})") from None
    except ValueError as exc:
        raise ValueError(f"{where} {exc}") from None
    array = np.frombuffer(bytearray(data), dtype=dtype)  # writable, as np.load gives it
    return array.reshape(shape[::-1]).T if fortran else array.reshape(shape)


def _numbers(value, where: str) -> np.ndarray:
    """A JSON list of numbers (null read as NaN) as float64; a clear error otherwise."""
    ok = isinstance(value, list) and all(
        v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in value
    )
    if not ok:
        raise ValueError(f"{where} must be a list of numbers; got {json.dumps(value)[:80]}")
    return np.array([np.nan if v is None else v for v in value], dtype=np.float64)
