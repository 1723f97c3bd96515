"""``facebooth bench pipeline``: the whole capture pipeline against the 2010 PHOTOFACE booth's.

Per seeded synthetic walker at the booth's 640x480 (moving, as walkers do), frames in
to height map out:

- ``facebooth``: :func:`facebooth.booth._walker.reconstruct_walker` (motion registration,
  ambient subtraction, face crop, EBPS normals calibrated on the booth's synthetic
  reference sphere and corrected for the near lights at the face's photometric distance
  (:func:`facebooth.booth._walker.booth_normals`), the weight mask, weighted multigrid Poisson
  integration, perspective, at that distance);
- ``photoface2010``: the Lambertian pipeline of the 2010 booth, measured in the same
  run: ambient subtraction, the same face crop, PHOTOFACE analytic normals (4-light
  least squares with the 3-light shadow check; the rig's light directions and
  inverse-square intensities at the nominal subject position), Frankot-Chellappa over
  the crop's pixels whose normal faces the camera, and the scale of the nominal subject
  distance.

Times are medians of repeated runs (the two pipelines alternate, so that a load on the
machine hits both alike) with BLAS limited to one thread; the stage times are the
medians of the facebooth pipeline's own stage timings. Heights are compared with the
synthetic ground truth in mm over the true skin mask intersected with the pipeline's
reconstructed mask, after removing the offset (the mean difference), as integration
leaves it free. The same figures with both heights rescaled to the true pixel size
separate the shape from the scale estimate.
"""

from __future__ import annotations

import time

import numpy as np

from facebooth._command import emit, progress
from facebooth._errors import UsageError
from facebooth.bench._args import add_out, add_parser, add_synthetic_walkers, add_table_size
from facebooth.bench._environment import benchmark_environment, describe_environment

TARGET_RATIO = 3.0
TARGET_RMSE_FRACTION = 1.0 / 3.0
STAGES = ("ambient", "register", "crop", "normals", "mask", "integrate")


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "pipeline",
        run,
        "the capture pipeline vs the 2010 PHOTOFACE pipeline (time, height RMSE)",
        __doc__,
    )
    add_synthetic_walkers(p, repeats=5, repeats_help="timed runs per pipeline (median)")
    add_table_size(p, "EBPS signature table size")
    add_out(p, "write per-walker height-error maps and overviews")


def _timed(func):
    t0 = time.perf_counter()
    result = func()
    return time.perf_counter() - t0, result


def _evaluate(height_mm, mask, box, truth, mm_per_pixel):
    """Height figures of a cropped result against the full-frame ground truth."""
    from facebooth.booth._pipeline import uncrop
    from reconstruct import height_error_map, height_error_stats

    shape = truth.height_mm.shape
    h = uncrop(np.asarray(height_mm, dtype=np.float64), box, shape)
    m = uncrop(np.asarray(mask, dtype=bool), box, shape)
    region = truth.face_mask & m & np.isfinite(h)
    own = height_error_stats(h, truth.height_mm, region)
    true_scale = height_error_stats(
        h * (truth.mm_per_pixel / mm_per_pixel), truth.height_mm, region
    )
    return {
        "rmse_mm": own["rmse"],
        "rmse_mm_true_scale": true_scale["rmse"],
        "pixels": own["pixels"],
        "face_kept": float(region.sum() / max(truth.face_mask.sum(), 1)),
        "non_face_fraction": float((m & ~truth.face_mask).sum() / max(m.sum(), 1)),
        "error_map": height_error_map(h, truth.height_mm, region),
        "full_height": h,
        "region": region,
    }


def _write_walker(out, subject, evals, recon, details, light_ids):
    from facebooth.booth._pipeline import overview_image
    from facebooth.outputs._images import false_colour, write_png

    out.mkdir(parents=True, exist_ok=True)
    lim = 10.0  # mm, the same symmetric colour range for both pipelines
    for name, ev in evals.items():
        write_png(
            out / f"walker{subject}_height_error_{name}.png",
            false_colour(ev["error_map"], lo=-lim, hi=lim),
        )
    write_png(
        out / f"walker{subject}_overview.png",
        overview_image(details.frames, recon, light_ids),
    )


def _common_pixel_rmse(ev_ours, ev_pf):
    """Both pipelines' offset-free height RMSE on the pixels both reconstructed."""
    common = ev_ours["region"] & ev_pf["region"]
    rmse = {}
    for name, ev in (("facebooth", ev_ours), ("photoface2010", ev_pf)):
        err = ev["error_map"][common]
        rmse[name] = float(np.sqrt(np.mean((err - err.mean()) ** 2)))
    return common, rmse


def _walker_row(subject, fs, truth, rig, timed, ev_ours, ev_pf):
    """The per-walker figures of one measured walker."""
    t_ours, t_theirs, stages, recon, details = timed
    common, common_rmse = _common_pixel_rmse(ev_ours, ev_pf)
    return {
        "subject": subject,
        "size": list(fs.frames.shape[1:]),
        "crop": {
            "method": details.crop.method,
            "box": list(details.crop.box),
        },
        "time_s": {
            "photoface2010": float(np.median(t_theirs)),
            "facebooth": float(np.median(t_ours)),
            "stages": {s: float(np.median([st.get(s, 0.0) for st in stages])) for s in STAGES},
        },
        "height_rmse_mm": {
            "photoface2010": ev_pf["rmse_mm"],
            "facebooth": ev_ours["rmse_mm"],
        },
        "height_rmse_mm_true_scale": {
            "photoface2010": ev_pf["rmse_mm_true_scale"],
            "facebooth": ev_ours["rmse_mm_true_scale"],
        },
        "height_rmse_mm_common_pixels": common_rmse,
        "evaluated_pixels": {
            "photoface2010": ev_pf["pixels"],
            "facebooth": ev_ours["pixels"],
            "common": int(common.sum()),
        },
        "mask": {
            "face_kept": ev_ours["face_kept"],
            "non_face_fraction": ev_ours["non_face_fraction"],
        },
        "mm_per_pixel": {
            "facebooth": recon.mm_per_pixel,
            "photoface2010": rig.mm_per_pixel(),
            "true": float(truth.mm_per_pixel),
        },
    }


def _measure_walker(subject, booth, cal, rig, options, args):
    """Time both pipelines on one walker and compare their heights with the truth.

    Returns the walker's row, or raises :class:`CaptureRejected` when the booth's
    pipeline rejects the walker.
    """
    from facebooth.booth._walker import reconstruct_walker
    from reconstruct import photoface2010

    fs, truth = booth.render_walker(subject, 0)

    def ours():
        return reconstruct_walker(fs, cal, rig, options)

    def theirs():
        return photoface2010(fs, rig, crop_detector=options.crop_detector)

    ours()  # warm-up (numba compiles on the first call)
    theirs()
    t_ours, t_theirs, stages = [], [], []
    for _ in range(args.repeats):  # alternating, so that a load on the machine hits both
        t, (height_pf, mask_pf, crop_pf, _) = _timed(theirs)
        t_theirs.append(t)
        t, (recon, details) = _timed(ours)
        t_ours.append(t)
        stages.append(recon.timings)
    ev_ours = _evaluate(recon.height, recon.mask, details.crop.box, truth, recon.mm_per_pixel)
    ev_pf = _evaluate(height_pf, mask_pf, crop_pf.box, truth, rig.mm_per_pixel())
    if args.out is not None:
        evals = {"facebooth": ev_ours, "photoface2010": ev_pf}
        _write_walker(args.out, subject, evals, recon, details, fs.light_ids)
    timed = (t_ours, t_theirs, stages, recon, details)
    return _walker_row(subject, fs, truth, rig, timed, ev_ours, ev_pf)


def _summary_text(payload) -> str:
    t = payload["time_s"]
    rm = payload["height_rmse_mm"]
    dominant = payload["profile"]["dominant_stage"]
    return (
        f"{payload['walkers']} walkers {payload['size'][0]}x{payload['size'][1]}: facebooth "
        f"{t['facebooth'] * 1e3:.0f} ms, "
        f"PHOTOFACE 2010 {t['photoface2010'] * 1e3:.0f} ms (ratio "
        f"{payload['ratio_to_photoface2010']:.2f}, target <= {TARGET_RATIO:g}); height RMSE "
        f"facebooth {rm['facebooth']:.2f} mm, 2010 {rm['photoface2010']:.2f} mm (fraction "
        f"{payload['rmse_fraction']:.2f}, target <= 1/3); slowest stage {dominant} "
        f"({t['stages'][dominant] * 1e3:.0f} ms)"
    )


def run(args):
    from capture import SyntheticBooth, default_rig
    from facebooth.booth._calibrate import calibrate_rig
    from facebooth.booth._walker import CaptureRejected, PipelineOptions

    rig = default_rig()
    booth = SyntheticBooth(seed=args.seed, rig=rig)
    sphere, _ = booth.render_sphere()
    cal, _, _ = calibrate_rig(sphere, rig, table_size=args.table_size)
    options = PipelineOptions()
    per_walker, rejected = [], []
    with benchmark_environment():
        for subject in progress(range(args.walkers), desc="walkers"):
            try:
                per_walker.append(_measure_walker(subject, booth, cal, rig, options, args))
            except CaptureRejected as exc:
                rejected.append({"subject": subject, "stage": exc.stage, "reason": exc.reason})
    if not per_walker:
        detail = "; ".join(f"{r['subject']}: {r['stage']}: {r['reason']}" for r in rejected)
        raise UsageError(f"every walker was rejected by the pipeline ({detail})")
    payload = _summary(args, per_walker, rejected, options)
    emit(args, payload, _summary_text(payload))


def _summary(args, per_walker, rejected, options):
    def mean(path):
        vals = []
        for row in per_walker:
            v = row
            for k in path:
                v = v[k]
            vals.append(v)
        return float(np.mean(vals))

    time_s = {
        "photoface2010": mean(("time_s", "photoface2010")),
        "facebooth": mean(("time_s", "facebooth")),
        "stages": {s: mean(("time_s", "stages", s)) for s in STAGES},
    }
    rmse = {k: mean(("height_rmse_mm", k)) for k in ("photoface2010", "facebooth")}
    rmse_true = {k: mean(("height_rmse_mm_true_scale", k)) for k in ("photoface2010", "facebooth")}
    ratio = time_s["facebooth"] / time_s["photoface2010"]
    fraction = rmse["facebooth"] / rmse["photoface2010"]
    stage_total = sum(time_s["stages"].values())
    shares = {s: v / stage_total for s, v in time_s["stages"].items()}
    dominant = max(shares, key=shares.get)
    meets_ratio = ratio <= TARGET_RATIO
    meets_rmse = fraction <= TARGET_RMSE_FRACTION
    notes = []
    if not meets_ratio:
        notes.append(
            f"ratio {ratio:.2f} > {TARGET_RATIO:g}: the {dominant} stage dominates "
            f"({100 * shares[dominant]:.0f} % of the facebooth pipeline's stage time)"
        )
    if not meets_rmse:
        notes.append(f"height RMSE fraction {fraction:.2f} > 1/3")
    return {
        "size": per_walker[0]["size"],
        "walkers": len(per_walker),
        "time_s": time_s,
        "ratio_to_photoface2010": ratio,
        "height_rmse_mm": rmse,
        "rmse_fraction": fraction,
        "height_rmse_mm_true_scale": rmse_true,
        "mask": {
            "face_kept": mean(("mask", "face_kept")),
            "non_face_fraction": mean(("mask", "non_face_fraction")),
        },
        "targets": {
            "ratio_to_photoface2010_max": TARGET_RATIO,
            "rmse_fraction_max": TARGET_RMSE_FRACTION,
        },
        "meets_targets": bool(meets_ratio and meets_rmse),
        "profile": {"stage_share": shares, "dominant_stage": dominant},
        "notes": notes,
        "error_metric": (
            "height RMSE (mm) against the synthetic ground truth over the true skin mask "
            "intersected with each pipeline's reconstructed mask, after removing the offset "
            "(the mean difference); each pipeline with its own scale (facebooth: perspective "
            "depth at the photometric distance; 2010: orthographic at the nominal subject "
            "distance); *_true_scale rescaled by the ratio of the ground truth's pixel size "
            "(at the head's centre) to the pipeline's; per_walker height_rmse_mm_common_pixels on the pixels both "
            "reconstructed"
        ),
        "timing": (
            f"median of {args.repeats} runs per walker after one warm-up, the two pipelines "
            "alternating; mean over walkers; BLAS limited to one thread"
        ),
        "pipelines": {
            "facebooth": (
                f"register ({'on' if options.register else 'off'}), ambient, crop "
                f"({options.crop_detector}), EBPS {options.lookup_method}/"
                f"{options.lookup_refine} ({options.implementation}; near-light "
                f"{'on: coarse pass, photometric distance, one look-up' if options.near_light else 'off'}), "
                f"weight mask, {options.integration} integration ({options.projection})"
            ),
            "photoface2010": (
                "ambient, the same crop, PHOTOFACE analytic normals, Frankot-Chellappa"
            ),
        },
        "seed": args.seed,
        "table_size": args.table_size,
        "rejected": rejected,
        "per_walker": per_walker,
        "environment": describe_environment(),
    }
