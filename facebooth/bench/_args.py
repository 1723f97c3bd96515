"""The options the research commands (``facebooth bench ...``, ``facebooth eval ...``) share.

Each helper adds one option with its range checked by argparse (``type=int_in(...)``), so
a bad value is a one-line usage error naming the option, the same in every command.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from facebooth._command import add_command, add_count, add_json_flag


def add_parser(subparsers, name: str, run, help: str, description: str):
    """A research command's parser with ``--json``, calling ``run(args)``.

    ``help`` is its line in the list of commands, ``description`` its ``--help`` text (the
    module's docstring, usually). The caller adds its own options to the returned parser.
    """
    p = add_command(subparsers, name, run, help, description)
    add_json_flag(p)
    return p


def add_seed(p, help: str = "booth seed (default 0)") -> None:
    p.add_argument("--seed", type=int, default=0, help=help)


def add_walkers(p, default: int = 3) -> None:
    add_count(p, "--walkers", default, f"synthetic walkers (default {default})")


def add_repeats(p, default: int, help: str) -> None:
    add_count(p, "--repeats", default, help)


def add_table_size(p, help: str = "signature table size") -> None:
    add_count(p, "--table-size", 10000, help, least=100)


def add_synthetic_walkers(p, *, walkers: int = 3, repeats: int, repeats_help: str) -> None:
    """``--walkers``, ``--seed`` and ``--repeats`` of the benchmarks on synthetic walkers."""
    add_walkers(p, walkers)
    add_seed(p)
    add_repeats(p, repeats, repeats_help)


def add_workers(p, help: str = "processes for rendering and reconstruction") -> None:
    p.add_argument("--workers", type=int, default=None, help=help)


def add_face_model(p, help: str = "Surrey Face Model folder (PCA identities)", **kwargs) -> None:
    kwargs.setdefault("metavar", "PATH")
    p.add_argument("--face-model", default=None, help=help, **kwargs)


def _variation(text: str) -> frozenset:
    import argparse

    from capture import check_variation

    try:
        return check_variation(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_variation(p, default: str = "") -> None:
    """``--variation expression,pose``: wider variation between a person's passes."""
    p.add_argument(
        "--variation",
        type=_variation,
        default=_variation(default) if default else frozenset(),
        metavar="LIST",
        help="wider variation between passes: comma-separated of expression, pose "
        f"(default {default or 'none'})",
    )


def add_out(p, help: str, **kwargs) -> None:
    kwargs.setdefault("type", Path)
    p.add_argument("--out", default=None, help=help, **kwargs)


def add_data(p, help: str = "research data folder (default: shared)", **kwargs) -> None:
    kwargs.setdefault("type", Path)
    p.add_argument("--data", default=None, help=help, **kwargs)


def add_targets(subparsers, command: str, help: str, package: str, targets) -> None:
    """``facebooth COMMAND TARGET``: one sub-command per target, each registered by the module
    ``PACKAGE._<target>`` (dashes as underscores) with its ``register(subparsers)``."""
    parser = subparsers.add_parser(command, help=help)
    sub = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    for name in targets:
        importlib.import_module(f"{package}._{name.replace('-', '_')}").register(sub)
