"""Where the shared research data sets are: ``FACEBOOTH_DATA`` or ``../shared/datasets``."""

from __future__ import annotations

import os
from pathlib import Path

from facebooth._errors import UsageError


def datasets_root() -> Path | None:
    """The folder holding the research data sets, or None when there is none.

    ``FACEBOOTH_DATA`` wins; otherwise ``shared/datasets`` beside the project checkout.
    The folder is read-only: write outputs elsewhere.
    """
    env = os.environ.get("FACEBOOTH_DATA")
    if env:
        path = Path(env)
        return path if path.is_dir() else None
    here = Path(__file__).resolve().parents[2]
    for candidate in (
        here.parent / "shared" / "datasets",
        Path.cwd().parent / "shared" / "datasets",
    ):
        if candidate.is_dir():
            return candidate
    return None


def dataset_dir(arg, name: str) -> Path:
    """The ``--data`` folder if given, else the data set ``name`` in :func:`datasets_root`."""
    if arg is not None:
        return Path(arg)
    root = datasets_root()
    if root is None:
        raise UsageError("no --data given and no research data folder found (set FACEBOOTH_DATA)")
    return root / name


def diligent_objects(root, names=None) -> list[str]:
    """The DiLiGenT normal-map objects under ``root``: all, or ``names`` (all of them known)."""
    from capture import diligent_normal_objects

    available = diligent_normal_objects(root)
    if names:
        unknown = sorted(set(names) - set(available))
        if unknown:
            raise UsageError(f"no such object under {root}: {', '.join(unknown)}")
        available = [n for n in available if n in names]
    return available
