"""The calibration's look-up tables kept on disk, so that a command does not rebuild them.

``facebooth identify`` is one process per walker: building the signature table's look-up
structures from the calibration (per-entry derivatives, the chart grid, its seeds and
the neighbour graph, by KD-tree queries) costs each run a few tenths of a second, more
than loading them. They are derived data of the calibration's model and of the code
that builds them, so the cache file is named by a hash of both: the model's arrays, the
sources of :mod:`reconstruct` and numpy's version (whose linear algebra builds the
chart). A changed calibration or a changed program finds no file and builds anew.

The folder is ``$FACEBOOTH_CACHE_DIR``, else ``$XDG_CACHE_HOME/facebooth``, else
``~/.cache/facebooth``; files are written whole (temporary file, then rename), 0600.
A file that does not read back (damaged, foreign) is rebuilt and replaced.
"""

from __future__ import annotations

import functools
import hashlib
import os
import uuid
import warnings
import zipfile
from pathlib import Path

import numpy as np

from reconstruct import Calibration, SignatureTable

# The format of the files; a new one when lookup_state's layout changes.
CACHE_FORMAT = "facebooth-table-cache/1"


def cache_dir() -> Path:
    """The folder of facebooth's caches (see the module's docstring)."""
    if os.environ.get("FACEBOOTH_CACHE_DIR"):
        return Path(os.environ["FACEBOOTH_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "facebooth"


@functools.cache
def _code_fingerprint() -> str:
    """The sources of the reconstruct package and numpy's version, hashed."""
    import reconstruct

    h = hashlib.sha256(np.__version__.encode())
    for path in sorted(Path(reconstruct.__file__).parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def table_key(calibration: Calibration) -> str:
    """The cache key of ``calibration``'s table: what it is built from, and by what code."""
    h = hashlib.sha256(f"{CACHE_FORMAT}\n{_code_fingerprint()}\n{calibration.degree}".encode())
    for name in ("coefficients", "table_normals"):
        a = np.ascontiguousarray(getattr(calibration, name), dtype=np.float64)
        h.update(f"{name}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def use_cached_table(calibration: Calibration, folder: Path | None = None) -> str:
    """Give ``calibration`` its look-up table from the cache, or build it and cache it.

    Parameters
    ----------
    calibration : Calibration
    folder : path, optional
        The cache folder (default :func:`cache_dir`); the files go in ``tables/``.

    Returns
    -------
    str
        ``"hit"`` (read from the cache), ``"stored"`` (built and written) or
        ``"unwritable"`` (built; the folder refused the file: a warning says why).
    """
    key = table_key(calibration)
    path = Path(folder or cache_dir()) / "tables" / f"{key}.npz"
    table = _read(path, key)
    if table is not None:
        calibration.use_table(table)
        return "hit"
    state = calibration.table.lookup_state()  # builds the table and its structures
    try:
        _write(path, {"cache_key": np.array(key), **state})
    except OSError as exc:
        warnings.warn(
            f"the calibration's look-up tables cannot be cached in {path.parent} ({exc}); "
            "every process builds them anew",
            RuntimeWarning,
            stacklevel=2,
        )
        return "unwritable"
    return "stored"


def _read(path: Path, key: str) -> SignatureTable | None:
    """The cached table of ``key``, or None when there is none that reads back whole."""
    try:
        with np.load(path, allow_pickle=False) as f:
            state = {name: f[name] for name in f.files}
    except FileNotFoundError:
        return None
    except (OSError, ValueError, zipfile.BadZipFile):  # damaged: rebuilt and replaced
        return None
    if str(state.pop("cache_key", "")) != key:  # a file under another file's name
        return None
    try:
        return SignatureTable.from_lookup_state(state)
    except ValueError:  # not a whole state
        return None


def _write(path: Path, arrays: dict) -> None:
    """``arrays`` as ``path`` (npz), through a new temporary file and a rename, 0600."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
