"""``facebooth demo``: the main job on the embedded default, the synthetic booth."""

from __future__ import annotations

from pathlib import Path

from facebooth._command import add_json_flag, emit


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
    p.add_argument("--subjects", type=int, default=6, help="people to enrol (default 6)")
    p.add_argument(
        "--train-people",
        type=int,
        default=10,
        help="people of the training population (default 10)",
    )
    p.add_argument("--seed", type=int, default=0, help="booth seed (default 0)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from facebooth._errors import UsageError
    from facebooth.booth._demo import run_demo

    if args.subjects < 2:
        raise UsageError(f"--subjects must be at least 2; got {args.subjects}")
    if args.train_people < 4:
        raise UsageError(f"--train-people must be at least 4; got {args.train_people}")
    result = run_demo(
        Path(args.out), subjects=args.subjects, train_people=args.train_people, seed=args.seed
    )
    emit(args, result["summary"], result["text"])
    return 0
