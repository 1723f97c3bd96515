"""Hostile calibration folders: what ``facebooth calibrate --out CAL`` writes, damaged.

One real calibration is made once per process from the synthetic booth's sphere (a small
table, to keep it fast) and written by the saver; every case copies its two files
(``calibration.json``, ``arrays.npz``) into the case's folder and damages them. The cases
load it as ``facebooth reconstruct --calibration CAL`` does, with the rig, the light count
and the light ids of the frames it is meant for.

The loader is ``facebooth.booth._calibration_io.load_calibration``: the calibration
folder has no loader in a public Python API (the command line is its public surface), so
this group names the module the commands import.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import os
import re
import zipfile
from pathlib import Path

import numpy as np

from tests.hostile.corpus import ACCEPTED, REFUSED, Case

GROUP = "calibration"
META = "calibration.json"
ARRAYS = "arrays.npz"
TABLE_SIZE = 500  # normals of the reference table: enough to be a table, fast to fit


@functools.cache
def reference() -> dict:
    """The reference calibration's files (bytes), its rig name and light ids, made once."""
    import tempfile

    import capture
    from facebooth.booth._calibrate import calibrate_rig
    from facebooth.booth._calibration_io import save_calibration

    booth = capture.SyntheticBooth(seed=0)
    sphere, _truth = booth.render_sphere()
    cal, _outline, _frames = calibrate_rig(sphere, booth.rig, table_size=TABLE_SIZE)
    with tempfile.TemporaryDirectory() as tmp:
        folder = save_calibration(cal, Path(tmp) / "cal")
        files = {name: (folder / name).read_bytes() for name in (META, ARRAYS)}
    return {"files": files, "rig": booth.rig.name, "light_ids": tuple(booth.rig.light_ids)}


def reference_meta() -> dict:
    return json.loads(reference()["files"][META])


def reference_arrays() -> dict[str, np.ndarray]:
    with np.load(io.BytesIO(reference()["files"][ARRAYS]), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def npz(arrays: dict, *, compressed: bool = False) -> bytes:
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **arrays)
    return buf.getvalue()


def npy_claiming(shape, descr="<f8", data=b"") -> bytes:
    """A ``.npy`` member whose header claims ``shape`` but which holds only ``data``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": descr, "fortran_order": False, "shape": tuple(shape)}
    )
    return buf.getvalue() + data


def zip_of(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def write_cal(folder: Path, *, meta=None, arrays=None, files=None) -> Path:
    """The reference calibration under ``folder``, with ``meta`` (dict, or raw bytes/str),
    ``arrays`` (dict of arrays, or raw bytes) or raw ``files`` (name -> bytes, None: absent)
    in place of its own."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "virtual").mkdir(exist_ok=True)  # as `facebooth calibrate --out` leaves it
    content = dict(reference()["files"])
    if meta is not None:
        content[META] = meta if isinstance(meta, bytes | str) else json.dumps(meta)
    if arrays is not None:
        content[ARRAYS] = arrays if isinstance(arrays, bytes) else npz(arrays)
    content.update(files or {})
    for name, data in content.items():
        if data is not None:
            (folder / name).write_bytes(data.encode() if isinstance(data, str) else data)
    return folder


def _load(folder: Path, **kwargs):
    from facebooth.booth._calibration_io import load_calibration

    ref = reference()
    given = {"rig": ref["rig"], "n_lights": len(ref["light_ids"]), "light_ids": ref["light_ids"]}
    given.update(kwargs)
    return lambda: load_calibration(folder, **given)


def cal_case(name, match="", *, expect=REFUSED, check=None, setup=None, load=None, **damage):
    """A case: the reference calibration with ``damage`` (see :func:`write_cal`); ``setup(tmp,
    folder)`` damages it further; ``load`` are keyword arguments of the loader."""

    def build(tmp):
        resolved = {k: (v() if callable(v) else v) for k, v in damage.items()}
        folder = write_cal(tmp / "cal", **resolved)
        if setup is not None:
            setup(tmp, folder)
        return _load(folder, **(load or {}))

    return Case(name, GROUP, build, expect, match, check)


def meta_with(**changes):
    def make():
        meta = reference_meta()
        for key, value in changes.items():
            if value is _DROP:
                del meta[key]
            else:
                meta[key] = value
        return meta

    return make


def arrays_with(transform):
    def make():
        arrays = reference_arrays()
        out = transform(arrays)
        return arrays if out is None else out

    return make


def meta_text(transform):
    """Raw JSON text of the reference metadata put through ``transform(text)``."""
    return lambda: transform(reference()["files"][META].decode())


_DROP = object()


def _set(key, value):
    def transform(arrays):
        arrays[key] = value(arrays[key]) if callable(value) else value

    return transform


def _drop(key):
    def transform(arrays):
        del arrays[key]

    return transform


def _folder_is_a_file(tmp):
    (tmp / "cal").write_bytes(b"x")
    return _load(tmp / "cal")


def _put(key, index, value):
    def transform(arrays):
        arrays[key] = arrays[key].copy()
        arrays[key][index] = value

    return transform


def _members_claiming(key, shape, descr="<f8"):
    """The reference npz with member ``key`` replaced by a header claiming ``shape``."""

    def make():
        members = {f"{k}.npy": _npy(v) for k, v in reference_arrays().items()}
        members[f"{key}.npy"] = npy_claiming(shape, descr, data=bytes(64))
        return zip_of(members)

    return make


def _npy(array) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def _crc_damaged():
    data = bytearray(reference()["files"][ARRAYS])
    data[len(data) // 3] ^= 0xFF  # inside a stored member's data: its CRC no longer holds
    return bytes(data)


def _deflate_bomb():
    """A compressed npz whose table_normals inflates to 1.2 GB of zeros (a 1.2 MB file)."""
    arrays = reference_arrays()
    buf = io.BytesIO()
    n = 50_000_000
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for key in ("coefficients", "table_signatures"):
            z.writestr(f"{key}.npy", _npy(arrays[key]))
        with z.open("table_normals.npy", "w", force_zip64=True) as member:
            member.write(npy_claiming((n, 3)))
            chunk = bytes(1 << 22)
            for _ in range(n * 24 // len(chunk)):
                member.write(chunk)
            member.write(bytes(n * 24 % len(chunk)))
    return buf.getvalue()


def _symlink(name, *, target=None):
    """Move ``name`` out of the folder (or use ``target``) and link to it from inside."""

    def setup(tmp, folder):
        where = Path(target) if target else tmp / f"elsewhere_{name}"
        if target is None:
            (folder / name).rename(where)
        else:
            (folder / name).unlink()
        (folder / name).symlink_to(where)

    return setup


def _replace(name, kind):
    def setup(tmp, folder):
        (folder / name).unlink()
        if kind == "folder":
            (folder / name).mkdir()
        elif kind == "fifo":
            os.mkfifo(folder / name)

    return setup


def _unit(cal) -> bool:
    norms = np.linalg.norm(cal.table_normals, axis=1)
    return (
        cal.n_lights == 4
        and cal.table_normals.shape == (TABLE_SIZE, 3)
        and bool(np.all(np.abs(norms - 1) < 1e-9))
    )


def _files_cases():
    return [
        cal_case("calibration as written (valid)", expect=ACCEPTED, check=_unit),
        cal_case(
            "calibration as written, loaded without rig (valid)",
            expect=ACCEPTED,
            check=_unit,
            load={"rig": None, "n_lights": None, "light_ids": None},
        ),
        Case("no folder at all", GROUP, lambda tmp: _load(tmp / "nothing"), REFUSED, "nothing"),
        Case(
            "the folder is a file",
            GROUP,
            _folder_is_a_file,
            REFUSED,
            "cal",
        ),
        cal_case("calibration.json missing", "calibration.json", files={META: None}),
        cal_case("arrays.npz missing", "arrays.npz", files={ARRAYS: None}),
        cal_case("calibration.json empty", "calibration.json.*JSON", files={META: b""}),
        cal_case("arrays.npz empty", "arrays.npz.*empty|arrays.npz.*not", files={ARRAYS: b""}),
        cal_case(
            "arrays.npz truncated to half",
            "arrays.npz",
            arrays=lambda: reference()["files"][ARRAYS][: len(reference()["files"][ARRAYS]) // 2],
        ),
        cal_case(
            "arrays.npz random bytes",
            "arrays.npz",
            arrays=lambda: np.random.default_rng(0).bytes(4096),
        ),
        cal_case("arrays.npz a CRC-damaged member", "arrays.npz", arrays=_crc_damaged),
        cal_case(
            "arrays.npz is one .npy (no zip)",
            "arrays.npz",
            arrays=lambda: _npy(reference_arrays()["coefficients"]),
        ),
        cal_case(
            "arrays.npz is a pickle",
            "arrays.npz",
            arrays=lambda: b"\x80\x04\x95" + bytes(64),
        ),
        cal_case(
            "arrays.npz member of dtype object (pickled)",
            "arrays.npz.*coefficients",
            arrays=lambda: zip_of(
                {
                    **{f"{k}.npy": _npy(v) for k, v in reference_arrays().items()},
                    "coefficients.npy": npy_claiming((4, 49), "|O", data=b"\x80\x04N."),
                }
            ),
        ),
        cal_case(
            "arrays.npz lacks table_signatures",
            "table_signatures",
            arrays=arrays_with(_drop("table_signatures")),
        ),
        cal_case(
            "arrays.npz member header garbage",
            "arrays.npz",
            arrays=lambda: zip_of(
                {
                    **{f"{k}.npy": _npy(v) for k, v in reference_arrays().items()},
                    "table_normals.npy": b"\x93NUMPY\x01\x00\x10\x00{'descr': ]]]   \n",
                }
            ),
        ),
        cal_case(
            "calibration.json symlink to outside",
            "outside",
            setup=_symlink(META),
        ),
        cal_case("arrays.npz symlink to outside", "outside", setup=_symlink(ARRAYS)),
        cal_case(
            "arrays.npz symlink to /dev/zero",
            "outside|regular file",
            setup=_symlink(ARRAYS, target="/dev/zero"),
        ),
        cal_case(
            "calibration.json is a folder", "calibration.json", setup=_replace(META, "folder")
        ),
        cal_case("arrays.npz is a folder", "arrays.npz", setup=_replace(ARRAYS, "folder")),
        cal_case("arrays.npz is a FIFO", "arrays.npz", setup=_replace(ARRAYS, "fifo")),
        cal_case("calibration.json is a FIFO", "calibration.json", setup=_replace(META, "fifo")),
    ]


def _arrays_cases():
    return [
        cal_case(
            "coefficients 1-D",
            "coefficients",
            arrays=arrays_with(_set("coefficients", lambda a: a.ravel())),
        ),
        cal_case(
            "coefficients 0-D",
            "coefficients",
            arrays=arrays_with(_set("coefficients", np.float64(1.0))),
        ),
        cal_case(
            "coefficients (4, 36) for degree 6",
            "coefficients",
            arrays=arrays_with(_set("coefficients", lambda a: a[:, :36])),
        ),
        cal_case(
            "coefficients 3-D",
            "coefficients",
            arrays=arrays_with(_set("coefficients", lambda a: a[None])),
        ),
        cal_case(
            "coefficients complex",
            "coefficients",
            arrays=arrays_with(_set("coefficients", lambda a: a + 1j)),
        ),
        cal_case(
            "coefficients of strings",
            "coefficients",
            arrays=arrays_with(_set("coefficients", lambda a: a.astype("U8"))),
        ),
        cal_case(
            "coefficients of booleans",
            "coefficients",
            arrays=arrays_with(_set("coefficients", lambda a: a > 0)),
        ),
        cal_case(
            "table_normals (500, 2)",
            "table_normals",
            arrays=arrays_with(_set("table_normals", lambda a: a[:, :2])),
        ),
        cal_case(
            "table_signatures 499 rows for 500 normals",
            "table_signatures",
            arrays=arrays_with(_set("table_signatures", lambda a: a[:-1])),
        ),
        cal_case(
            "table_signatures of 3 lights",
            "table_signatures",
            arrays=arrays_with(_set("table_signatures", lambda a: a[:, :3])),
        ),
        cal_case(
            "empty table (0 normals)",
            "table_normals",
            arrays=arrays_with(
                lambda a: {
                    **a,
                    "table_normals": a["table_normals"][:0],
                    "table_signatures": a["table_signatures"][:0],
                }
            ),
        ),
        cal_case(
            "NaN coefficient",
            "coefficients",
            arrays=arrays_with(_put("coefficients", (2, 5), np.nan)),
        ),
        cal_case(
            "inf in table_signatures",
            "table_signatures",
            arrays=arrays_with(_put("table_signatures", (7, 1), np.inf)),
        ),
        cal_case(
            "table normals of length 2",
            "table_normals.*unit",
            arrays=arrays_with(_set("table_normals", lambda a: 2 * a)),
        ),
        cal_case(
            "one table normal of length 0",
            "table_normals.*unit",
            arrays=arrays_with(_put("table_normals", 3, 0.0)),
        ),
        cal_case(
            "table normals facing away (z < 0)",
            "table_normals",
            arrays=arrays_with(_set("table_normals", lambda a: a * [1, 1, -1])),
        ),
        cal_case(
            "table signatures not unit",
            "table_signatures.*unit",
            arrays=arrays_with(_set("table_signatures", lambda a: 3 * a)),
        ),
        cal_case(
            "npz header claims 10^9 x 3 table normals",
            "table_normals",
            arrays=_members_claiming("table_normals", (10**9, 3)),
        ),
        cal_case(
            "npz header claims 2^62 coefficients",
            "coefficients",
            arrays=_members_claiming("coefficients", (2**31, 2**31)),
        ),
        cal_case(
            "npz header claims a negative shape",
            "table_normals",
            arrays=_members_claiming("table_normals", (-1, 3)),
        ),
        cal_case(
            "npz deflate bomb: 1.2 GB of table normals in 1.2 MB",
            "table_normals|arrays.npz",
            arrays=_deflate_bomb,
        ),
    ]


def _meta_cases():
    deep = "[" * 100_000 + "]" * 100_000
    return [
        cal_case("calibration.json []", "calibration.json", meta="[]"),
        cal_case("calibration.json 100000 [", "calibration.json.*nested", meta=deep),
        cal_case(
            "calibration.json meta nested 60 deep",
            "calibration.json.*nested",
            meta=meta_with(meta=json.loads("[" * 60 + "]" * 60)),
        ),
        cal_case(
            "calibration.json non-UTF-8",
            "calibration.json.*UTF-8",
            meta=meta_text(lambda t: t.replace('"L1"', '"L\xe9"').encode("latin-1")),
        ),
        cal_case(
            "calibration.json 50 MB of padding",
            "calibration.json.*bytes",
            meta=meta_text(lambda t: t + " " * 50_000_000),
        ),
        cal_case(
            "calibration.json duplicate keys",
            "calibration.json.*duplicate",
            meta=meta_text(lambda t: t[:-1] + ', "degree": 2}'),
        ),
        cal_case("version true", "calibration.json.*version", meta=meta_with(version=True)),
        cal_case("version 1.0", "calibration.json.*version", meta=meta_with(version=1.0)),
        cal_case("format missing", "calibration.json", meta=meta_with(format=_DROP)),
        cal_case(
            "degree 1e999",
            "calibration.json.*(degree|range)",
            meta=meta_text(lambda t: t.replace('"degree": 6', '"degree": 1e999')),
        ),
        cal_case(
            "degree of 5000 digits",
            "calibration.json.*(degree|digits|large)",
            meta=meta_text(lambda t: t.replace('"degree": 6', '"degree": ' + "9" * 5000)),
        ),
        cal_case("degree 6.5", "calibration.json.*degree", meta=meta_with(degree=6.5)),
        cal_case("degree '6'", "calibration.json.*degree", meta=meta_with(degree="6")),
        cal_case("degree true", "calibration.json.*degree", meta=meta_with(degree=True)),
        cal_case("degree -1", "degree", meta=meta_with(degree=-1)),
        cal_case("degree missing", "degree", meta=meta_with(degree=_DROP)),
        cal_case(
            "residual null (NaN)", "residuals", meta=meta_with(residuals=[0.01, None, 0.01, 0.01])
        ),
        cal_case(
            "residual Infinity",
            "calibration.json|residuals",
            meta=meta_text(
                lambda t: re.sub(r'"residuals": \[\s*[^,]+', '"residuals": [Infinity', t)
            ),
        ),
        cal_case(
            "residual negative", "residuals", meta=meta_with(residuals=[0.01, -0.01, 0.01, 0.01])
        ),
        cal_case("residuals of 3 lights", "residuals", meta=meta_with(residuals=[0.01] * 3)),
        cal_case("residuals a string", "residuals", meta=meta_with(residuals="small")),
        cal_case("n_lights 3 for 4 arrays", "n_lights|3 lights", meta=meta_with(n_lights=3)),
        cal_case(
            "table_size 10^12 declared for 500",
            "table_size",
            meta=meta_with(table_size=10**12),
        ),
        cal_case("n_basis 36 declared for 49", "n_basis", meta=meta_with(n_basis=36)),
        cal_case("created a number", "created", meta=meta_with(created=12)),
        cal_case("created empty", "created", meta=meta_with(created="")),
        cal_case("sphere a list", "sphere", meta=meta_with(sphere=[["radius", 3]])),
        cal_case("meta a list of pairs", "'meta'", meta=meta_with(meta=[["a", 1]])),
    ]


def _rig_cases():
    ref_ids = ["L1", "L2", "L3", "L4"]
    return [
        cal_case("another rig's name", "rig", meta=meta_with(rig="other-booth")),
        cal_case("rig empty string", "rig", meta=meta_with(rig="")),
        cal_case("rig null", "rig", meta=meta_with(rig=None)),
        cal_case("rig a number", "rig", meta=meta_with(rig=7)),
        cal_case("rig missing", "rig", meta=meta_with(rig=_DROP)),
        cal_case("frames of 3 lights", "3 lights", load={"n_lights": 3}),
        cal_case(
            "frames of other light ids",
            "lights",
            load={"light_ids": ("A", "B", "C", "D")},
        ),
        cal_case("light ids of 3 names", "light_ids", meta=meta_with(light_ids=ref_ids[:3])),
        cal_case(
            "light ids duplicated",
            "light_ids.*unique|duplicate",
            meta=meta_with(light_ids=["L1", "L1", "L3", "L4"]),
            load={"light_ids": None},
        ),
        cal_case(
            "light ids a 4-character string",
            "light_ids",
            meta=meta_with(light_ids="L1L2"),
            load={"light_ids": None},
        ),
        cal_case(
            "light ids of numbers",
            "light_ids",
            meta=meta_with(light_ids=[1, 2, 3, 4]),
            load={"light_ids": None},
        ),
        cal_case(
            "light id with a newline",
            "light_ids|printable",
            meta=meta_with(light_ids=["L1", "L2\n", "L3", "L4"]),
            load={"light_ids": None},
        ),
    ]


def calibration_cases() -> list[Case]:
    cases = _files_cases() + _arrays_cases() + _meta_cases() + _rig_cases()
    return [dataclasses.replace(c, name=f"cal: {c.name}") for c in cases]
