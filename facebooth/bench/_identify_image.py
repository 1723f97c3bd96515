"""``facebooth bench identify-image``: recognition of single photos by illumination cones.

The synthetic booth captures ``--subjects`` people once (session 0, through the whole
pipeline: rendering, EBPS, integration, alignment) and their cone templates are enrolled
in a fresh gallery. Each person is then photographed ``--photos`` times in later sessions
(new pose, expression, distance and room light) under a random distant lamp within
``--max-angle`` of the camera axis, which the booth never used (one grey 640 x 480 frame,
same sensor), and ``--strangers`` never-enrolled people once each. Every photo is
identified through the gallery as ``facebooth identify-image`` does. Reported: the rank-1
and rank-5 rates of the enrolled people's photos, the distances of mated and best
non-mated candidates, the threshold at the equal error rate of known/unknown decisions,
which face crop started the fit, and the time per photo as a ratio to the booth's own
reconstruction time per walker in the same run (BLAS on one thread).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from facebooth._command import add_count, emit, float_in, progress
from facebooth.bench._args import add_out, add_parser, add_seed, add_workers


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "identify-image",
        run,
        "single photos under random lamps vs cone templates",
        __doc__,
    )
    add_count(p, "--subjects", 20, "enrolled people (default 20)", least=2)
    add_count(p, "--photos", 5, "photos per person (default 5)")
    add_count(p, "--strangers", 10, "never-enrolled people (default 10)", least=0)
    p.add_argument(
        "--max-angle",
        type=float_in(0, 90, lo_open=True),
        default=60.0,
        help="largest lamp angle to the axis, degrees",
    )
    p.add_argument("--method", choices=("subspace", "cone"), default="subspace")
    add_seed(p)
    add_workers(p, "processes for the enrolment")
    add_out(p, "write example PNGs here", metavar="DIR")


def run(args) -> int:
    from facebooth.bench._environment import benchmark_environment

    with benchmark_environment():
        return _run(args)


def _photo_jobs(args):
    """(subject, session, label, enrolled) of every photo: later sessions, then strangers."""
    photos = [
        (s, k + 1, f"s{s:04d}", True) for s in range(args.subjects) for k in range(args.photos)
    ]
    photos += [
        (args.subjects + j, 1, f"x{args.subjects + j:04d}", False) for j in range(args.strangers)
    ]
    return photos


def _enrol(gallery, ok, booth, seed) -> float:
    """Enrol every reconstructed capture's cone template; seconds per capture."""
    from facebooth.booth._cones import cone_template_data
    from gallery_db import CaptureData

    t0 = time.perf_counter()
    for r in ok:
        data = cone_template_data(r.aligned)
        cap = CaptureData(
            content_hash=f"synthetic-{seed}-{r.subject}-{r.session}",
            rig=booth.rig.name,
            templates=(data,),
            session=r.session,
        )
        gallery.enroll(r.subject, [cap])
    return (time.perf_counter() - t0) / max(len(ok), 1)


def _photo_row(result, label, session, mated, light, elapsed) -> dict:
    """What one identified photo tells: the mated rank, the distances, the crop used."""
    ranked = [m.subject for m in result.candidates]
    dist = {m.subject: m.distance for m in result.candidates}
    rank = ranked.index(label) + 1 if label in ranked else None
    best_other = min((d for s, d in dist.items() if s != label), default=np.nan)
    return {
        "subject": label,
        "session": session,
        "enrolled": mated,
        "light": [float(v) for v in light],
        "light_angle_deg": float(np.degrees(np.arccos(np.clip(light[2], -1, 1)))),
        "rank": rank,
        "best": ranked[0],
        "best_distance": result.candidates[0].distance,
        "mated_distance": dist.get(label),
        "best_nonmated_distance": best_other,
        "crop_method": result.crops[0]["method"],
        "time_s": elapsed,
    }


def _identify_photos(args, booth, gallery, n_enrolled, photos):
    """Render and identify every photo through the gallery; the rows and a few examples."""
    from capture._synth_photo import render_photo
    from facebooth.booth._cones import identify_image
    from recognition import random_light_directions

    px_per_mm = 1.0 / booth.rig.mm_per_pixel()
    lights = random_light_directions(len(photos), seed=args.seed + 1, max_angle=args.max_angle)
    rows, examples = [], []
    for i, (subject, session, label, mated) in enumerate(
        progress(photos, desc="identifying photos")
    ):
        image, _truth = render_photo(booth, subject, session, lights[i], seed=i)
        t0 = time.perf_counter()
        result = identify_image(
            gallery,
            image,
            top_k=n_enrolled,
            px_per_mm=px_per_mm,
            method=args.method,
            rig=booth.rig.name,
        )
        elapsed = time.perf_counter() - t0
        rows.append(_photo_row(result, label, session, mated, lights[i], elapsed))
        if args.out and len(examples) < 6:
            examples.append((image, label, result))
    return rows, examples


def _rates(rows) -> dict:
    """Rank-1/5 rates, the EER of known/unknown decisions, rank-1 by lamp angle, crops."""
    from facebooth.bench._population import median

    mated = [r for r in rows if r["enrolled"] and r["rank"] is not None]
    n_mated_photos = sum(r["enrolled"] for r in rows)
    known = np.array([r["best_distance"] for r in mated if r["rank"] == 1])
    unknown = np.array(
        [r["best_distance"] for r in rows if not r["enrolled"]]
        + [r["best_nonmated_distance"] for r in mated]
    )
    eer_value, eer_thr = _eer(known, unknown)
    by_angle = {}
    for lo, hi in ((0, 30), (30, 45), (45, 60), (60, 90)):
        sel = [r for r in rows if r["enrolled"] and lo <= r["light_angle_deg"] < hi]
        if sel:
            by_angle[f"{lo}-{hi}"] = {
                "photos": len(sel),
                "rank1": sum(r["rank"] == 1 for r in sel) / len(sel),
            }
    crops = {}
    for r in rows:
        crops[r["crop_method"]] = crops.get(r["crop_method"], 0) + 1
    return {
        "photos": n_mated_photos,
        "rank1": sum(r["rank"] == 1 for r in mated) / max(n_mated_photos, 1),
        "rank5": sum(r["rank"] <= 5 for r in mated) / max(n_mated_photos, 1),
        "rank1_by_lamp_angle": by_angle,
        "distance": {
            "mated_median": median(r["mated_distance"] for r in mated),
            "best_nonmated_median": median(r["best_nonmated_distance"] for r in mated),
            "stranger_best_median": median(r["best_distance"] for r in rows if not r["enrolled"]),
        },
        "eer_known_unknown": eer_value,
        "distance_threshold_at_eer": eer_thr,
        "crop_methods": crops,
    }


def _run(args) -> int:
    from facebooth.bench._environment import describe_environment
    from facebooth.bench._population import (
        booth_calibration,
        median,
        process_synthetic,
        split_ok,
    )
    from gallery_db import Gallery

    t_start = time.perf_counter()
    booth, calibration = booth_calibration(args.seed)
    jobs = [(s, 0, f"s{s:04d}", "0") for s in range(args.subjects)]
    enrolled = process_synthetic(
        jobs,
        seed=args.seed,
        face_model=None,
        calibration=calibration,
        workers=args.workers,
        desc="enrolling",
    )
    ok, failed = split_ok(enrolled)
    with tempfile.TemporaryDirectory(prefix="facebooth-bench-") as tmp:
        url = f"sqlite:///{Path(tmp) / 'gallery.sqlite'}"
        with Gallery(url, create=True) as gallery:
            template_s = _enrol(gallery, ok, booth, args.seed)
            rows, examples = _identify_photos(args, booth, gallery, len(ok), _photo_jobs(args))
    rates = _rates(rows)
    t_photo = median(r["time_s"] for r in rows)
    t_recon = median(r.reconstruct_s for r in ok)
    payload = {
        "subjects": args.subjects,
        "enrolled": len(ok),
        "failed_enrolments": [{"subject": r.subject, "reason": r.reason} for r in failed],
        "photos": rates.pop("photos"),
        "stranger_photos": args.strangers,
        "max_lamp_angle_deg": args.max_angle,
        "method": args.method,
        **rates,
        "time_s": {
            "identify_per_photo": t_photo,
            "reconstruct_per_walker": t_recon,
            "cone_template_per_capture": template_s,
            "total": time.perf_counter() - t_start,
        },
        "speed_ratio_identify_photo_to_reconstruct_walker": t_photo / t_recon,
        "worst_photos": sorted(
            (r for r in rows if r["enrolled"]), key=lambda r: -(r["rank"] or 1e9)
        )[:5],
        "seed": args.seed,
        "environment": describe_environment(),
    }
    if args.out:
        payload["files"] = {"examples_png": str(_examples_png(examples, Path(args.out)))}
    text = (
        f"rank-1 {payload['rank1']:.3f}, rank-5 {payload['rank5']:.3f} over {payload['photos']} "
        f"photos of {len(ok)} enrolled people under random lamps within {args.max_angle:g} deg "
        f"({args.method}); EER known/unknown {payload['eer_known_unknown']:.3f} at distance "
        f"{payload['distance_threshold_at_eer']:.3f}; "
        f"{t_photo:.2f} s per photo = {t_photo / t_recon:.2f}x a booth reconstruction"
    )
    emit(args, payload, text)
    return 0


def _eer(known, unknown):
    """Equal error rate of "known if distance <= t" and its threshold t (NaN if empty).

    ``known``: best distances of correctly ranked enrolled people; ``unknown``: best
    distances of strangers and best non-mated distances of enrolled people. The rate is
    :func:`recognition.eer` of the negated distances (similarities); the threshold is the
    smallest distance of the operating point where the two error rates are closest.
    """
    from recognition import det, eer

    if not (len(known) and len(unknown)):
        return float("nan"), float("nan")
    mated, nonmated = -known, -unknown  # a smaller distance is a better match
    fmr, fnmr, thresholds = det(mated, nonmated)
    # the rates as counts over sizes, so that ties between operating points are exact
    fmr = np.rint(fmr * len(nonmated)) / len(nonmated)
    fnmr = np.rint(fnmr * len(mated)) / len(mated)
    gap = np.abs(fnmr - fmr)[::-1]  # in increasing distance, as the threshold grows
    i = len(gap) - 1 - int(np.argmin(gap))
    return eer(mated, nonmated), float(-thresholds[i])


def _examples_png(examples, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(
        1, max(1, len(examples)), figsize=(3 * max(1, len(examples)), 3.4), squeeze=False
    )
    for ax, (image, label, result) in zip(axes[0], examples, strict=False):
        ax.imshow(np.sqrt(np.clip(image, 0, 1)), cmap="gray")
        ax.axis("off")
        best = result.candidates[0]
        ax.set_title(
            f"{label}: {best.subject}\nd={best.distance:.3f}",
            color="green" if best.subject == label else "red",
            fontsize=9,
        )
    fig.tight_layout()
    path = out / "identify_image_examples.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
