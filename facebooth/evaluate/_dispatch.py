"""``facebooth eval TARGET``: accuracy on labelled or ground-truth data (``--json``).

Each target is a module ``facebooth.evaluate._<target>`` with ``register(subparsers)``.
"""

from __future__ import annotations

from facebooth.bench._args import add_targets

EVAL_TARGETS: tuple[str, ...] = ("identify", "integrate", "normals", "reconstruct", "yaleb")


def register(subparsers) -> None:
    add_targets(
        subparsers,
        "eval",
        "evaluations on ground truth and labelled galleries",
        "facebooth.evaluate",
        EVAL_TARGETS,
    )
