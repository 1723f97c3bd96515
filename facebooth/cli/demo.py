"""``facebooth demo``: the main job on the embedded default, the synthetic booth."""

from __future__ import annotations

from pathlib import Path

from facebooth._command import add_json_flag, emit, int_in


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the main job end to end on the synthetic booth",
        description="Render a synthetic booth session (reference sphere, a training population, "
        "people to enrol, later walkers and strangers), calibrate, train, enrol and identify; "
        "writes everything under --out.",
    )
    p.add_argument(
        "--out", default="facebooth-demo", help="output folder (default ./facebooth-demo)"
    )
    p.add_argument("--subjects", type=int_in(2), default=6, help="people to enrol (default 6)")
    p.add_argument(
        "--train-people",
        type=int_in(4),
        default=10,
        help="people of the training population (default 10)",
    )
    p.add_argument("--seed", type=int, default=0, help="booth seed (default 0)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from facebooth.booth._demo import run_demo

    result = run_demo(
        Path(args.out), subjects=args.subjects, train_people=args.train_people, seed=args.seed
    )
    emit(args, result["summary"], result["text"])
    return 0
