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
        The files are malformed, a figure is NaN or infinite (:func:`check_figures`), or
        the calibration was made for other frames.
    """
    path = Path(path)
    meta_file = path / META
    if not meta_file.is_file():
        raise FileNotFoundError(f"no calibration at {path} (missing {META})")
    try:
        meta = json.loads(meta_file.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_file} is not valid JSON: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{meta_file} is not a facebooth calibration")
    if meta.get("version") != VERSION:
        raise ValueError(
            f"{meta_file} has calibration format version {meta.get('version')}; "
            f"this facebooth reads version {VERSION}"
        )
    arrays_file = path / ARRAYS
    if not arrays_file.is_file():
        raise FileNotFoundError(f"calibration {path} is missing {ARRAYS}")
    with np.load(arrays_file, allow_pickle=False) as z:
        missing = {"coefficients", "table_normals", "table_signatures"} - set(z.files)
        if missing:
            raise ValueError(f"{arrays_file} lacks arrays {sorted(missing)}")
        arrays = {k: z[k] for k in ("coefficients", "table_normals", "table_signatures")}
    for key in ("rig", "degree", "residuals", "created"):
        if key not in meta:
            raise ValueError(f"{meta_file} lacks {key!r}")
    residuals = _numbers(meta["residuals"], f"{meta_file}: 'residuals'")
    try:
        cal = Calibration(
            rig=str(meta["rig"]),
            degree=int(meta["degree"]),
            coefficients=arrays["coefficients"],
            table_normals=arrays["table_normals"],
            table_signatures=arrays["table_signatures"],
            residuals=residuals,
            created=str(meta["created"]),
            light_ids=tuple(meta.get("light_ids", ())),
            sphere=dict(meta.get("sphere", {})),
            meta=dict(meta.get("meta", {})),
        )
    except (TypeError, ValueError) as exc:
        raise ValueError(f"calibration {path}: {exc}") from None
    check_figures(cal, f"calibration {path}")
    if meta.get("n_lights") not in (None, cal.n_lights):
        raise ValueError(
            f"{meta_file} says {meta['n_lights']} lights but its arrays hold {cal.n_lights}"
        )
    cal.check_compatible(rig=rig, n_lights=n_lights, light_ids=light_ids)
    return cal


def _numbers(value, where: str) -> np.ndarray:
    """A JSON list of numbers (null read as NaN) as float64; a clear error otherwise."""
    ok = isinstance(value, list) and all(
        v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in value
    )
    if not ok:
        raise ValueError(f"{where} must be a list of numbers; got {json.dumps(value)[:80]}")
    return np.array([np.nan if v is None else v for v in value], dtype=np.float64)
