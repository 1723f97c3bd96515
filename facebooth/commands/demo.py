"""``facebooth demo``: the main job on the embedded default, the synthetic booth."""

from __future__ import annotations

from pathlib import Path

from facebooth._output import add_json_flag, emit


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "demo",
        help="run the main job end to end on the synthetic booth",
        description="Render a small synthetic booth session (reference sphere, walkers with ground "
        "truth) and run the pipeline on it; writes everything under --out.",
    )
    p.add_argument(
        "--out", default="facebooth-demo", help="output folder (default ./facebooth-demo)"
    )
    p.add_argument("--subjects", type=int, default=4, help="synthetic subjects (default 4)")
    p.add_argument("--seed", type=int, default=0, help="booth seed (default 0)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from facebooth._demo import run_demo
    from facebooth._errors import UsageError

    if args.subjects < 2:
        raise UsageError(f"--subjects must be at least 2; got {args.subjects}")
    result = run_demo(Path(args.out), subjects=args.subjects, seed=args.seed)
    emit(args, result["summary"], result["text"])
    return 0
