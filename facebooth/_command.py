"""Printing results: JSON with ``--json``, a short human summary otherwise; progress bars."""

from __future__ import annotations

import json
import math
import sys

import numpy as np


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN; null says "not measured"
    return value


def to_json(payload) -> str:
    """Serialise ``payload`` (numpy scalars and arrays allowed; NaN becomes null)."""
    return json.dumps(_jsonable(payload), indent=2)


def add_json_flag(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print the results as one JSON object")


def emit(args, payload: dict, summary: str | None = None) -> None:
    """Print ``payload`` as JSON when ``args.json`` is set, else ``summary`` (or the JSON)."""
    if getattr(args, "json", False) or summary is None:
        print(to_json(payload))
    else:
        print(summary)


def progress(iterable, *, total=None, desc=None):
    """A tqdm bar on an interactive terminal; the bare iterable otherwise (CI, pipes)."""
    if not sys.stderr.isatty():
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, leave=False, file=sys.stderr)
