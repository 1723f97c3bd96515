"""``facebooth bench TARGET``: benchmarks that print figures (``--json``) measured in one run.

Each target is a module ``facebooth.bench._<target>`` with ``register(subparsers)``.
"""

from __future__ import annotations

import importlib

BENCH_TARGETS: tuple[str, ...] = (
    "concurrency",
    "flatbed",
    "identify",
    "identify-image",
    "integrate",
    "normals",
    "pipeline",
    "register",
    "render",
)


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "bench", help="benchmarks (speed as ratios to a baseline measured in the same run)"
    )
    sub = parser.add_subparsers(dest="target", metavar="TARGET", required=True)
    for name in BENCH_TARGETS:
        importlib.import_module(f"facebooth.bench._{name.replace('-', '_')}").register(sub)
