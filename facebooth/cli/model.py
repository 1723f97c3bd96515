"""``facebooth model build | info``: the recognition model packaged with facebooth.

``build`` renders a synthetic population (procedural faces, several sessions each with
pose and expression variation), runs the booth's pipeline on it, learns the descriptor
and the matcher from most people and the threshold with its interval and score
calibration from the others, and writes the model file; the same command on the same
platform writes the same bytes (the README gives the command of the shipped model).
``info`` prints a model file's provenance and figures (default: the shipped one).
"""

from __future__ import annotations

import shlex
import sys

from facebooth._command import add_command, add_count, add_json_flag, emit, float_in, int_in


def register(subparsers) -> None:
    parser = subparsers.add_parser("model", help="the shipped recognition model (build, info)")
    sub = parser.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    p = add_command(sub, "build", run_build, "build a model file from the synthetic booth", __doc__)
    p.add_argument("--out", required=True, help="model file to write (.npz)")
    add_count(p, "--people", 1000, "synthetic people (default 1000)", least=20)
    add_count(p, "--sessions", 3, "passes per person (default 3)", least=2)
    p.add_argument(
        "--holdout",
        type=float_in(0, 0.9, lo_open=True, hi_open=True),
        default=0.3,
        help="share of people held out for the threshold (default 0.3)",
    )
    p.add_argument("--seed", type=int_in(0), default=0, help="synthetic booth seed (default 0)")
    p.add_argument(
        "--variation",
        default="expression,pose",
        help="variation between passes: comma-separated of expression, pose (default both)",
    )
    p.add_argument(
        "--target-fmr",
        type=float_in(0, 1, lo_open=True, hi_open=True),
        default=1e-3,
        help="false-match rate of the stored threshold (default 1e-3)",
    )
    p.add_argument("--bootstrap", type=int_in(1), default=200, help="bootstrap replicates (200)")
    p.add_argument(
        "--workers", type=int_in(1), default=None, help="processes (default: cores, at most 4)"
    )
    add_json_flag(p)
    p = add_command(sub, "info", run_info, "a model file's provenance and figures")
    p.add_argument("file", nargs="?", default=None, help="model file (default: the shipped one)")
    add_json_flag(p)


def run_build(args) -> int:
    from capture import check_variation
    from facebooth._errors import UsageError
    from facebooth.bench._environment import benchmark_environment
    from facebooth.bench._model_build import build_model

    try:
        variation = check_variation(args.variation)
    except ValueError as exc:
        raise UsageError(f"--variation: {exc}") from None
    command = "facebooth model " + " ".join(shlex.quote(a) for a in sys.argv[2:])
    with benchmark_environment():
        figures = build_model(
            args.out,
            people=args.people,
            sessions=args.sessions,
            holdout=args.holdout,
            seed=args.seed,
            variation=variation,
            target_fmr=args.target_fmr,
            n_boot=args.bootstrap,
            workers=args.workers,
            command=command,
        )
    s = figures["support"]
    text = (
        f"wrote {figures['file']} ({figures['bytes'] / 1e6:.2f} MB, sha256 {figures['sha256'][:16]}...): "
        f"threshold {figures['threshold']:.4f} at FMR {figures['target_fmr']:g} "
        f"[{s['interval'][0]:.4f}, {s['interval'][1]:.4f}] from {s['n_nonmated']} non-mated "
        f"comparisons of {s['n_people']} held-out people; FNMR {s['fnmr']:.4f}"
    )
    emit(args, figures, text)
    return 0


def run_info(args) -> int:
    import hashlib
    from pathlib import Path

    from facebooth.booth._shipped import read_model_file, shipped_model_path

    path = Path(args.file) if args.file else shipped_model_path()
    _models, header = read_model_file(path)
    support = {k: v for k, v in header["support"].items() if k != "calibration"}
    payload = {
        "file": str(path),
        "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
        "name": header["name"],
        "descriptor_version": header["descriptor"]["version"],
        "matcher": header["matcher"]["name"],
        "threshold": header["threshold"],
        "target_fmr": header["target_fmr"],
        "support": support,
        "provenance": header["provenance"],
    }
    text = (
        f"{payload['name']} ({path}): threshold {payload['threshold']:.4f} at FMR "
        f"{payload['target_fmr']:g}, interval [{support['interval'][0]:.4f}, "
        f"{support['interval'][1]:.4f}], {support['n_nonmated']} non-mated comparisons; made by: "
        f"{header['provenance'].get('command')}"
    )
    emit(args, payload, text)
    return 0
