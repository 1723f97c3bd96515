"""``facebooth synth``: write a labelled synthetic booth data set with ground truth."""

from __future__ import annotations

from facebooth._command import add_command, add_count, add_json_flag, emit


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "synth",
        run,
        "render synthetic walkers, the reference sphere and a labelled manifest",
        "Render N subjects x K sessions of synthetic walkers with ground truth "
        "(normals, height, albedo, masks, pose), the reference sphere, and manifest.csv.",
    )
    add_count(p, "--subjects", 5, "number of subjects (default 5)")
    add_count(p, "--sessions", 2, "sessions per subject (default 2)")
    add_count(p, "--strangers", 0, "extra never-enrolled walkers, one session each", least=0)
    p.add_argument(
        "--seed", type=int, default=0, help="booth seed; same seed, same bytes (default 0)"
    )
    p.add_argument("--out", required=True, help="output folder (must be empty or absent)")
    p.add_argument(
        "--face-model",
        default=None,
        metavar="PATH",
        help="Surrey Face Model folder for PCA identities",
    )
    p.add_argument(
        "--no-motion", action="store_true", help="render without walking motion between frames"
    )
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty output folder")
    add_json_flag(p)


def run(args) -> int:
    from facebooth.booth._synthesis import write_synthetic_booth

    summary = write_synthetic_booth(
        args.out,
        subjects=args.subjects,
        sessions=args.sessions,
        seed=args.seed,
        face_model=args.face_model,
        strangers=args.strangers,
        motion=not args.no_motion,
        overwrite=args.overwrite,
    )
    text = (
        f"wrote {summary['framesets']} frame sets ({summary['subjects']} subjects x {summary['sessions']} sessions"
        f" + {summary['strangers']} strangers) to {args.out}\n"
        f"calibration sphere: {summary['calibration']}\nmanifest: {summary['manifest']}"
    )
    emit(args, summary, text)
    return 0
