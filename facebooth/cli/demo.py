"""``facebooth demo``: the main job on the embedded default, the synthetic booth."""

from __future__ import annotations

from pathlib import Path

from facebooth._command import add_command, add_count, add_json_flag, emit


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "demo",
        run,
        "run the main job end to end on the synthetic booth",
        "Render a synthetic booth session (reference sphere, people to enrol, later walkers "
        "and strangers), calibrate, enrol and identify with the shipped model (no site "
        "training); writes everything under --out.",
    )
    p.add_argument(
        "--out", default="facebooth-demo", help="output folder (default ./facebooth-demo)"
    )
    add_count(p, "--subjects", 6, "people to enrol (default 6)", least=2)
    p.add_argument("--seed", type=int, default=0, help="booth seed (default 0)")
    add_json_flag(p)


def run(args) -> int:
    from facebooth.booth._demo import run_demo

    result = run_demo(Path(args.out), subjects=args.subjects, seed=args.seed)
    emit(args, result["summary"], result["text"])
    return 0
