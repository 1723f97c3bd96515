"""``facebooth bench render``: how long the synthetic booth takes to render a frame set.

Seeded walkers (subjects 0..n-1, session 0) are rendered at the rig's size (640x480 for
the built-in rig) with the session's walking motion and standing still, and the
reference sphere once. Each render runs once untimed (numba compiles or loads its
kernels, the booth builds its wall maps and caches the person's identity), then
``--repeats`` timed times with BLAS limited to one thread; per walker the median of the
repeats, reported as the median and the worst over walkers. Issue 2's target: one
moving walker's frame set in well under a second.
"""

from __future__ import annotations

import numpy as np

from facebooth._command import emit, progress
from facebooth.bench._args import add_face_model, add_parser, add_synthetic_walkers


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "render",
        run,
        "time the synthetic booth's renders (moving and still walkers, the sphere)",
        __doc__,
    )
    add_synthetic_walkers(p, repeats=3, repeats_help="timed renders per case (median)")
    add_face_model(p, "Surrey Face Model folder: PCA identities instead of the procedural ones")


def run(args):
    from capture import SyntheticBooth
    from facebooth.bench._environment import (
        benchmark_environment,
        describe_environment,
        median_time,
    )

    booth = SyntheticBooth(seed=args.seed, face_model=args.face_model)
    moving, still = [], []
    with benchmark_environment():
        for subject in progress(range(args.walkers), total=args.walkers, desc="walkers"):
            t, _ = median_time(
                lambda s=subject: booth.render_walker(s, 0, motion=True), repeats=args.repeats
            )
            moving.append(t)
            t, _ = median_time(
                lambda s=subject: booth.render_walker(s, 0, motion=False), repeats=args.repeats
            )
            still.append(t)
        t_sphere, _ = median_time(booth.render_sphere, repeats=args.repeats)
        environment = describe_environment()

    w, h = booth.rig.image_size
    payload = {
        "size": [h, w],
        "walkers": args.walkers,
        "seed": args.seed,
        "repeats": args.repeats,
        "face_model": None if args.face_model is None else str(args.face_model),
        "render_walker_s": {"median": float(np.median(moving)), "max": float(np.max(moving))},
        "render_walker_still_s": {"median": float(np.median(still)), "max": float(np.max(still))},
        "render_sphere_s": float(t_sphere),
        "environment": environment,
    }
    summary = (
        f"render {w}x{h}, {args.walkers} walkers: moving {np.median(moving):.3f} s median "
        f"({np.max(moving):.3f} s max), still {np.median(still):.3f} s median, "
        f"sphere {t_sphere:.3f} s"
    )
    emit(args, payload, summary)
    return 0
