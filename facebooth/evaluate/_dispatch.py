"""``facebooth eval TARGET``: accuracy on labelled or ground-truth data (``--json``).

Each target is a module ``facebooth.evaluate._<target>`` with ``register(subparsers)``.
"""

from __future__ import annotations

import importlib

EVAL_TARGETS: tuple[str, ...] = ("identify", "integrate", "normals", "reconstruct", "yaleb")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "eval", help="evaluations on ground truth and labelled galleries"
    )
    sub = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    for name in EVAL_TARGETS:
        importlib.import_module(f"facebooth.evaluate._{name}").register(sub)
