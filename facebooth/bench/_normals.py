"""``facebooth bench normals``: EBPS against Woodham and PHOTOFACE on synthetic glossy skin.

Seeded synthetic walkers at the booth's 640x480 (no motion) are reconstructed, dark
frame subtracted, by Woodham least squares and the PHOTOFACE 2010 4/3-light method
(with the rig's light directions and falloff-scaled intensities at the nominal subject
point) and by EBPS calibrated on the booth's reference sphere (perspective sphere
normals). Every method runs on the whole frame. Times are medians over repeated runs
in this process with BLAS limited to one thread, summed over the walkers: ``time_s``
times each method in a block of its own runs (warm caches; the targets are judged on
it), ``time_s_interleaved`` times them in turns, one call of each per round, so that a
change of load falls on all alike and each starts with the caches the others left (as
a stage of a pipeline does: Woodham, which streams the frames once, then loses most,
about 30 %). Angular
errors are over the ground-truth skin mask where the method returned a normal.

``ebps_near`` is the booth's whole normal stage (:func:`facebooth.booth._walker.booth_normals`):
a far-light look-up of every 4th pixel and its weight mask find the face, the face's
distance is found photometrically on it (:func:`reconstruct.estimate_distance`, around
the rig's nominal distance) and one look-up of the whole frame corrects for the near
lights within a margin of that face (far-light elsewhere); its time counts all of it.
``ebps_near_true_distance_error_deg`` is the near-light look-up at the geometric-mean
true depth of the skin (an oracle, for scale).

``lookup_error_deg`` measures the look-up alone: the skin pixels' true normals are
rendered through the fitted shading model itself and looked up again (grid search plus
the affine refinement); the angle to the true normal is then the distance to the exact
inverse of the fitted model. ``lookup_error_deg_float32`` is the same with the
signatures in float32, the precision the booth's frames are computed in.
"""

from __future__ import annotations

import numpy as np

from facebooth._command import emit, progress
from facebooth.bench._args import add_parser, add_synthetic_walkers, add_table_size
from facebooth.bench._environment import (
    benchmark_environment,
    describe_environment,
    interleaved_times,
    median_time,
)

TARGET_ERROR_RATIO = 0.5  # mean angular error, to Woodham's and to PHOTOFACE's
TARGET_TIME_RATIO = 5.0  # time, to Woodham's
TARGET_LOOKUP_DEG = 0.3  # look-up error against the fitted model's exact inverse


def _meets(payload, name, ratio_key) -> dict:
    """Which of the issue's targets the variant ``name`` meets, with the ratios."""
    a = payload["angular_error_deg"]
    to_woodham = a[name]["mean"] / a["woodham"]["mean"]
    to_photoface = a[name]["mean"] / a["photoface"]["mean"]
    out = {
        "error_to_woodham": to_woodham,
        "error_to_photoface": to_photoface,
        "time_to_woodham": payload[ratio_key],
        "error": bool(max(to_woodham, to_photoface) <= TARGET_ERROR_RATIO),
        "time": bool(payload[ratio_key] <= TARGET_TIME_RATIO),
        # in both precisions: the booth's frames are looked up in float32
        "lookup": bool(
            max(payload["lookup_error_deg"]["mean"], payload["lookup_error_deg_float32"]["mean"])
            <= TARGET_LOOKUP_DEG
        ),
    }
    out["all"] = out["error"] and out["time"] and out["lookup"]
    return out


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "normals",
        run,
        "EBPS vs Woodham and PHOTOFACE on synthetic glossy skin (time, error)",
        __doc__,
    )
    add_synthetic_walkers(p, repeats=7, repeats_help="timed runs per method (median)")
    add_table_size(p)


def _calibration(sphere, rig, table_size):
    """EBPS calibrated on the ambient-free reference sphere, and its near-light model."""
    from capture._ambient import subtract_ambient
    from reconstruct import NearLights, calibrate_sphere, find_sphere

    sframes = subtract_ambient(sphere)[0].frames
    outline = find_sphere(sframes)
    cal = calibrate_sphere(
        sframes,
        center=outline.center,
        radius=outline.radius,
        focal=rig.focal_px,
        principal_point=rig.principal_point,
        table_size=table_size,
        rig=rig.name,
        light_ids=rig.light_ids,
    )
    cal.table.prepare("grid")
    near = NearLights.from_calibration(
        cal,
        rig.light_positions,
        sphere_radius_m=float(sphere.meta["radius_m"]),
        focal=rig.focal_px,
        principal_point=rig.principal_point,
    )
    return cal, near


def _methods(rig, cal, near):
    """The timed methods (frames to normals) and the booth's whole normal stage."""
    from facebooth.booth._walker import booth_normals
    from reconstruct import ebps_normals, photoface_normals, woodham_normals

    point = np.array([0.0, 0.0, -rig.subject_distance_m])
    lights = rig.light_directions_at(point)
    dist2 = np.sum((rig.light_positions - point) ** 2, axis=1)
    inten = rig.light_intensities / dist2
    inten = inten / inten.mean()

    def booth_stage(frames):
        # the booth's normal stage on the whole frame (see the module's docstring)
        return booth_normals(frames, cal, near, initial_distance_m=rig.subject_distance_m)

    methods = {
        "woodham": lambda f: woodham_normals(f, lights, inten)[0],
        "photoface": lambda f: photoface_normals(f, lights, inten)[0],
        "ebps": lambda f: ebps_normals(f, cal).normals,
        "ebps_near": lambda f: booth_stage(f).result.normals,
    }
    return methods, booth_stage


def _lookup_errors(cal, truth):
    """The look-up's error against the fitted model's exact inverse, float64 and float32."""
    from reconstruct import angular_error, evaluate_shading

    gt = truth.normals[truth.face_mask].astype(np.float64)
    s = evaluate_shading(cal.coefficients, gt, cal.degree)
    lit = (s > 1e-3 * s.max()).sum(axis=1) >= 3
    n, _, _, _ = cal.table.lookup(s[lit], method="grid", refine="affine")
    n32, _, _, _ = cal.table.lookup(s[lit].astype(np.float32), method="grid", refine="affine")
    return angular_error(n, gt[lit]), angular_error(n32, gt[lit])


def _measure(walkers, methods, booth_stage, cal, near, repeats):
    """Times and errors of every method over the walkers (see the module's docstring)."""
    from reconstruct import angular_error, ebps_normals

    times = {k: 0.0 for k in methods}
    times_interleaved = {k: 0.0 for k in methods}
    errors = {k: [] for k in methods}
    lookup, lookup32, oracle, distances, true_distances = [], [], [], [], []
    for frames, truth in walkers:
        for name, fn in methods.items():
            t, normals = median_time(lambda fn=fn, frames=frames: fn(frames), repeats=repeats)
            times[name] += t
            ok = truth.face_mask & np.all(np.isfinite(normals), axis=2)
            errors[name].append(angular_error(normals[ok], truth.normals[ok]))
        # the same methods timed in turns (see interleaved_times): cold caches
        walker_times, _ = interleaved_times(
            {name: (lambda fn=fn, frames=frames: fn(frames)) for name, fn in methods.items()},
            repeats=repeats,
        )
        for name, t in walker_times.items():
            times_interleaved[name] += t
        distances.append(booth_stage(frames).distance_m)
        # the same correction at the skin's true (geometric-mean) depth: an oracle
        true_depth = float(np.exp(np.mean(np.log(truth.depth_m[truth.face_mask]))))
        true_distances.append(true_depth)
        res = ebps_normals(frames, cal, near_lights=near, depth=true_depth)
        ok = truth.face_mask & res.valid
        oracle.append(angular_error(res.normals[ok], truth.normals[ok]))
        lk, lk32 = _lookup_errors(cal, truth)
        lookup.append(lk)
        lookup32.append(lk32)
    return {
        "time_s": times,
        "time_s_interleaved": times_interleaved,
        "errors": {k: np.concatenate(v) for k, v in errors.items()},
        "lookup": np.concatenate(lookup),
        "lookup32": np.concatenate(lookup32),
        "oracle": np.concatenate(oracle),
        "distances": distances,
        "true_distances": true_distances,
    }


def _payload(args, rig, cal, m) -> dict:
    times, times_interleaved = m["time_s"], m["time_s_interleaved"]
    lk, lk32, oracle = m["lookup"], m["lookup32"], m["oracle"]
    payload = {
        "size": [rig.image_size[1], rig.image_size[0]],
        "walkers": args.walkers,
        "time_s": times,
        "ratio_ebps_to_woodham": times["ebps"] / times["woodham"],
        "ratio_ebps_near_to_woodham": times["ebps_near"] / times["woodham"],
        "pixels": "whole 640x480 frame for every method; errors over the skin mask",
        # a second measurement: the methods in turns, each round one call of every
        # method, so that each starts with the caches the others left (as a stage of a
        # pipeline does); the targets are judged on time_s (each method in a block)
        "time_s_interleaved": times_interleaved,
        "ratio_ebps_to_woodham_interleaved": times_interleaved["ebps"]
        / times_interleaved["woodham"],
        "ratio_ebps_near_to_woodham_interleaved": times_interleaved["ebps_near"]
        / times_interleaved["woodham"],
        "angular_error_deg": {
            k: {"mean": float(v.mean()), "median": float(np.median(v))}
            for k, v in m["errors"].items()
        },
        "lookup_error_deg": {"mean": float(lk.mean()), "p99": float(np.percentile(lk, 99))},
        "lookup_error_deg_float32": {
            "mean": float(lk32.mean()),
            "p99": float(np.percentile(lk32, 99)),
        },
        "ebps_near_true_distance_error_deg": {
            "mean": float(oracle.mean()),
            "median": float(np.median(oracle)),
        },
        "distance_m": {
            "photometric": m["distances"],
            "true_skin_mean": m["true_distances"],
        },
        "lookup_implementation": "numba kernel on the frames: seeded chart grid (exact search "
        "in ambiguous cells) + one precomputed affine Gauss-Newton step; ebps_near adds a "
        "coarse look-up and weight mask, the photometric distance on it and one near-light "
        "correction round at the start entry within the face's margin; the booth's float32 "
        "frames are computed in float32 (lookup_error_deg: float64 signatures, in float64; "
        "lookup_error_deg_float32: the same in float32)",
        "seed": args.seed,
        "repeats": args.repeats,
        "table_size": int(cal.table_normals.shape[0]),
        "environment": describe_environment(1),
    }
    # the targets, for the plain look-up and for the booth's whole normal stage
    payload["targets"] = {
        "error_ratio_max": TARGET_ERROR_RATIO,
        "time_ratio_max": TARGET_TIME_RATIO,
        "lookup_error_mean_max_deg": TARGET_LOOKUP_DEG,
    }
    payload["meets_targets"] = {
        name: _meets(payload, name, ratio_key)
        for name, ratio_key in (
            ("ebps", "ratio_ebps_to_woodham"),
            ("ebps_near", "ratio_ebps_near_to_woodham"),
        )
    }
    return payload


def run(args):
    from capture import SyntheticBooth, default_rig
    from capture._ambient import subtract_ambient
    from reconstruct import ebps_normals

    rig = default_rig()
    booth = SyntheticBooth(seed=args.seed, rig=rig)
    sphere, _ = booth.render_sphere()
    walkers = []
    for subject in progress(range(args.walkers), total=args.walkers, desc="rendering"):
        fs, truth = booth.render_walker(subject=subject, session=0, motion=False)
        walkers.append((subtract_ambient(fs)[0].frames, truth))
    cal, near = _calibration(sphere, rig, args.table_size)
    methods, booth_stage = _methods(rig, cal, near)
    with benchmark_environment(1):
        ebps_normals(walkers[0][0][:, :8, :8], cal)  # compile the kernel outside the timing
        measured = _measure(walkers, methods, booth_stage, cal, near, args.repeats)
    payload = _payload(args, rig, cal, measured)
    a = payload["angular_error_deg"]
    summary = (
        f"{args.walkers} walkers 640x480: EBPS {a['ebps']['mean']:.2f} deg, Woodham "
        f"{a['woodham']['mean']:.2f}, PHOTOFACE {a['photoface']['mean']:.2f}; EBPS/Woodham time "
        f"{payload['ratio_ebps_to_woodham']:.1f}x; near-light EBPS {a['ebps_near']['mean']:.2f} deg "
        f"({payload['ratio_ebps_near_to_woodham']:.1f}x); look-up error "
        f"{payload['lookup_error_deg']['mean']:.3f} deg"
    )
    emit(args, payload, summary)
