"""``facebooth bench TARGET``: benchmarks that print figures (``--json``) measured in one run.

Each target is a module ``facebooth.bench._<target>`` with ``register(subparsers)``.
"""

from __future__ import annotations

from facebooth.bench._args import add_targets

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
    "startup",
    "search",
)


def register(subparsers) -> None:
    add_targets(
        subparsers,
        "bench",
        "benchmarks (speed as ratios to a baseline measured in the same run)",
        "facebooth.bench",
        BENCH_TARGETS,
    )
