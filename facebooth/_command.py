"""What every command shares (the booth's, the benchmarks' and the evaluations'): the
command's parser and the common kinds of option, argument types that check ranges, printing
results (JSON with ``--json``, a short human summary otherwise), progress bars.

The argument types are ``type=`` factories: argparse calls them on the option's text and
turns their :class:`argparse.ArgumentTypeError` into a one-line usage error (exit 2) that
names the option, so no command checks a range by hand after parsing.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import math
import sys
from collections.abc import Mapping

import numpy as np


def _bound_text(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'greater than' if lo_open else 'at least'} {lo}"
    return f"{'less than' if hi_open else 'at most'} {hi}"


def _ranged(kind, name, lo, hi, lo_open, hi_open):
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {name}; got {text!r}") from None
        if kind is float and not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number; got {text!r}")
        below = lo is not None and (value <= lo if lo_open else value < lo)
        above = hi is not None and (value >= hi if hi_open else value > hi)
        if below or above:
            bounds = _bound_text(lo, hi, lo_open, hi_open)
            raise argparse.ArgumentTypeError(f"must be {bounds}; got {text}")
        return value

    parse.__name__ = name  # argparse names the type in its messages
    return parse


def int_in(lo: int | None = None, hi: int | None = None):
    """An argparse ``type=`` for a whole number in ``[lo, hi]`` (either end may be open-ended)."""
    return _ranged(int, "a whole number", lo, hi, False, False)


def float_in(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
):
    """An argparse ``type=`` for a finite number in the interval from ``lo`` to ``hi``.

    ``lo_open`` / ``hi_open`` exclude the end itself (``float_in(0, lo_open=True)`` is
    "positive").
    """
    return _ranged(float, "a number", lo, hi, lo_open, hi_open)


def jsonable(value, *, nan_as_none: bool = True):
    """``value`` made of JSON's types: dicts (string keys), lists, numbers, strings, None.

    Dataclass instances become dicts of their fields, mappings dicts, tuples lists,
    datetimes ISO 8601 text, numpy arrays and scalars Python lists and numbers. JSON has
    no NaN or infinity: with ``nan_as_none`` they become None ("not measured"); without
    it they stay floats (for stores whose JSON accepts them).
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v, nan_as_none=nan_as_none) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v, nan_as_none=nan_as_none) for v in value]
    if isinstance(value, dt.datetime):
        return value.isoformat()
    if isinstance(value, np.ndarray | np.generic):
        return jsonable(value.tolist(), nan_as_none=nan_as_none)
    if nan_as_none and isinstance(value, float) and not math.isfinite(value):
        return None
    return value


_jsonable = jsonable  # the research commands' name for it


def to_json(payload) -> str:
    """Serialise ``payload`` (numpy scalars and arrays allowed; NaN becomes null)."""
    return json.dumps(jsonable(payload), indent=2)


def add_command(subparsers, name: str, run, help: str, description: str | None = None):
    """A command's parser, calling ``run(args)``.

    ``help`` is its line in the list of commands, ``description`` its ``--help`` text. The
    caller adds the command's options to the returned parser.
    """
    p = subparsers.add_parser(name, help=help, description=description)
    p.set_defaults(func=run)
    return p


def add_count(p, flag: str, default: int | None, help: str, *, least: int = 1, **kwargs) -> None:
    """A whole number of at least ``least`` (people, sessions, walkers, repeats, ...)."""
    p.add_argument(flag, type=int_in(least), default=default, help=help, **kwargs)


def add_choice(p, flag: str, choices: tuple, help: str) -> None:
    """One of ``choices``, the first being the default."""
    p.add_argument(flag, choices=choices, default=choices[0], help=help)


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
