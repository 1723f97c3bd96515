"""``facebooth bench integrate``: weighted Poisson against Frankot-Chellappa on synthetic walkers.

Seeded synthetic walkers at the booth's 640x480 (no motion, so that only integration
is measured) go through the booth's pipeline up to the normals (ambient subtraction,
crop, EBPS calibrated on the booth's reference sphere with the near-light correction at
the photometric distance, and the weight mask); the masked normals, placed back on the
camera's 640x480 grid, are then integrated by Frankot-Chellappa (FFT) and by the
weighted multi-scale Poisson solver with the weight map, both as perspective normals
(the log-depth's gradient, with the camera's intrinsics) and scaled by the same
distance. Times are medians of repeated runs with BLAS limited to one thread, averaged
over the walkers; heights are compared with the ground truth in mm after removing the
best offset of each connected component of the mask (both methods leave the offset
free). The same two integrators also run on the ground-truth normals over the same mask
at the true distance, which separates what integration loses from the errors of the
EBPS normals themselves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from facebooth._command import emit, progress
from facebooth.bench._args import add_out, add_parser, add_synthetic_walkers
from facebooth.bench._environment import benchmark_environment, describe_environment, median_time

TARGET_RMSE_FRACTION = 1.0 / 3.0
TARGET_RATIO = 10.0


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "integrate",
        run,
        "weighted Poisson vs Frankot-Chellappa on synthetic walkers (time, height RMSE)",
        __doc__,
    )
    add_synthetic_walkers(p, repeats=5, repeats_help="timed runs per method (median)")
    p.add_argument(
        "--implementation",
        choices=("auto", "numba", "numpy"),
        default="auto",
        help="multigrid kernels: numba (also 'auto', the default) or the numpy reference",
    )
    add_out(p, "write per-walker height-error PNGs and the Poisson height maps and meshes")


def height_rmse_mm(height_mm, truth_mm, mask):
    """RMSE over ``mask`` after removing the best offset of each 4-connected component."""
    from reconstruct import height_error_stats

    return height_error_stats(height_mm, truth_mm, mask, per_component=True)["rmse"]


@dataclass
class Scene:
    """Normals to integrate and what to compare the result with.

    ``intrinsics`` None: orthographic normals, heights in pixels times
    ``truth.mm_per_pixel``. Otherwise perspective normals (camera matrix of the
    normals' grid) and depths scaled by ``distance_m`` (the pipeline's estimate) or
    ``true_distance_m`` (for the ground-truth normals).
    """

    normals: np.ndarray
    mask: np.ndarray
    weight: np.ndarray
    truth: object
    intrinsics: np.ndarray | None = None
    distance_m: float | None = None
    true_distance_m: float | None = None


def _height_mm(result, scene, *, true_scale=False):
    """Height toward the camera in mm from an integrator's output."""
    if scene.intrinsics is None:
        return result * float(scene.truth.mm_per_pixel)
    d = scene.true_distance_m if true_scale else scene.distance_m
    # each component has geometric-mean depth 1 (see reconstruct.integrate)
    return (1.0 - result) * (1000.0 * d)


def _walker(booth, cal, rig, subject):
    from facebooth.booth._pipeline import uncrop
    from facebooth.booth._walker import PipelineOptions, reconstruct_walker

    fs, truth = booth.render_walker(subject, 0, motion=False)
    recon, details = reconstruct_walker(fs, cal, rig, PipelineOptions(register=False))
    box, size = details.crop.box, details.crop.image_size
    normals = uncrop(recon.normals, box, size)
    mask = uncrop(recon.mask, box, size, fill=False) & np.all(np.isfinite(normals), axis=2)
    weight = uncrop(recon.weight, box, size, fill=0.0)
    depth = truth.depth_m[mask & np.isfinite(truth.depth_m)].astype(np.float64)
    return Scene(
        normals=normals,
        mask=mask,
        weight=weight,
        truth=truth,
        intrinsics=rig.intrinsics,
        distance_m=float(details.scale.distance_m),
        true_distance_m=float(np.exp(np.mean(np.log(depth)))),
    )


def _mean_angle_deg(a, b, mask):
    from reconstruct import angular_error_stats

    return angular_error_stats(a, b, mask)["mean_deg"]


def _offset_free_error(height_mm, truth_mm, mask):
    from reconstruct import height_error_map

    return height_error_map(height_mm, truth_mm, mask)


def _write_walker(out, subject, h_fc, h_p, truth, mask, normals):
    """Error maps of both methods (same colour range) and the Poisson surface's files."""
    from facebooth.outputs._export import export_surface
    from facebooth.outputs._images import false_colour, write_png

    lim = 10.0  # mm, symmetric colour range of the error maps
    for name, h in (("frankot_chellappa", h_fc), ("poisson", h_p)):
        err = _offset_free_error(h, truth.height_mm, mask)
        write_png(out / f"walker{subject}_error_{name}.png", false_colour(err, lo=-lim, hi=lim))
    export_surface(
        out,
        h_p,
        mm_per_pixel=float(truth.mm_per_pixel),
        normals=normals,
        albedo=getattr(truth, "albedo", None),
        prefix=f"walker{subject}_height",
        mesh_name=f"walker{subject}_mesh",
    )


def _scenes(seed, walkers):
    """Yield a :class:`Scene` of each of ``walkers`` synthetic walkers."""
    from capture import SyntheticBooth
    from facebooth.booth._calibrate import calibrate_rig

    booth = SyntheticBooth(seed=seed)
    sphere, _ = booth.render_sphere()
    rig = booth.rig
    cal, _, _ = calibrate_rig(sphere, rig)
    for subject in range(walkers):
        yield _walker(booth, cal, rig, subject)


def _walker_figures(scene, args):
    """Time both integrators on one walker; their height errors on its EBPS and true normals.

    Returns the walker's row (without its number), the two heights in mm and the solver's
    information.
    """
    from reconstruct import frankot_chellappa, integrate

    normals, mask, weight, truth = scene.normals, scene.mask, scene.weight, scene.truth
    k = scene.intrinsics
    t_fc, h_fc = median_time(
        lambda n=normals, m=mask, k=k: frankot_chellappa(n, m, intrinsics=k),
        repeats=args.repeats,
    )
    t_p, (h_p, info) = median_time(
        lambda n=normals, m=mask, w=weight, k=k: integrate(
            n,
            m,
            weight=w,
            intrinsics=k,
            implementation=args.implementation,
            return_info=True,
        ),
        repeats=args.repeats,
    )
    h_fc = _height_mm(h_fc, scene)
    h_p = _height_mm(h_p, scene)
    # the same integrators on the true normals over the same mask: what the
    # integration itself loses, apart from the errors of the EBPS normals
    mt = mask & np.all(np.isfinite(truth.normals), axis=2)
    tn = truth.normals
    fc_true = _height_mm(frankot_chellappa(tn, mt, intrinsics=k), scene, true_scale=True)
    p_true = _height_mm(integrate(tn, mt, weight=weight, intrinsics=k), scene, true_scale=True)
    row = {
        "pixels": int(mask.sum()),
        "components": info["components"],
        "cg_iterations": info["iterations"],
        "time_s": {"frankot_chellappa": t_fc, "poisson": t_p},
        "height_rmse_mm": {
            "frankot_chellappa": height_rmse_mm(h_fc, truth.height_mm, mask),
            "poisson": height_rmse_mm(h_p, truth.height_mm, mask),
        },
        "height_rmse_mm_true_normals": {
            "frankot_chellappa": height_rmse_mm(fc_true, truth.height_mm, mt),
            "poisson": height_rmse_mm(p_true, truth.height_mm, mt),
        },
        "ebps_mean_angular_error_deg": _mean_angle_deg(normals, tn, mt),
    }
    return row, h_fc, h_p, info


def _payload(args, size, per_walker, info) -> dict:
    methods = ("frankot_chellappa", "poisson")

    def mean_of(key):
        return {m: float(np.mean([w[key][m] for w in per_walker])) for m in methods}

    times = {m: sum(w["time_s"][m] for w in per_walker) for m in methods}
    rmse = mean_of("height_rmse_mm")
    rmse_true = mean_of("height_rmse_mm_true_normals")
    ratio = times["poisson"] / times["frankot_chellappa"]
    return {
        "size": size,
        "walkers": args.walkers,
        "seed": args.seed,
        "time_s": {k: v / args.walkers for k, v in times.items()},
        "ratio_poisson_to_fc": ratio,
        "height_rmse_mm": rmse,
        "rmse_fraction_poisson_to_fc": rmse["poisson"] / rmse["frankot_chellappa"],
        "height_rmse_mm_true_normals": rmse_true,
        "rmse_fraction_true_normals": rmse_true["poisson"] / rmse_true["frankot_chellappa"],
        "targets": {
            "rmse_fraction_max": TARGET_RMSE_FRACTION,
            "ratio_poisson_to_fc_max": TARGET_RATIO,
        },
        "meets_targets": bool(
            rmse["poisson"] <= TARGET_RMSE_FRACTION * rmse["frankot_chellappa"]
            and ratio <= TARGET_RATIO
        ),
        "solver": {
            "poisson": f"{info.get('solver')} ({info.get('implementation')} kernels) on the "
            "mask's bounding box, tol 1e-6",
            "frankot_chellappa": "scipy.fft rfft2 of the whole frame, gradients zero outside the mask",
        },
        "per_walker": per_walker,
        "environment": describe_environment(),
    }


def run(args):
    per_walker, size, info = [], None, {}
    scenes = _scenes(args.seed, args.walkers)
    with benchmark_environment():
        for subject in progress(range(args.walkers), desc="walkers"):
            scene = next(scenes)
            size = list(scene.mask.shape)
            row, h_fc, h_p, info = _walker_figures(scene, args)
            if args.out is not None:
                _write_walker(args.out, subject, h_fc, h_p, scene.truth, scene.mask, scene.normals)
            per_walker.append({"subject": subject, **row})
    payload = _payload(args, size, per_walker, info)
    rmse, rmse_true = payload["height_rmse_mm"], payload["height_rmse_mm_true_normals"]
    text = (
        f"{args.walkers} walkers {size[0]}x{size[1]}: "
        f"FC {payload['time_s']['frankot_chellappa'] * 1e3:.1f} ms, "
        f"Poisson {payload['time_s']['poisson'] * 1e3:.1f} ms "
        f"(ratio {payload['ratio_poisson_to_fc']:.2f}); "
        f"height RMSE FC {rmse['frankot_chellappa']:.2f} mm, Poisson {rmse['poisson']:.2f} mm "
        f"(true normals: FC {rmse_true['frankot_chellappa']:.2f}, "
        f"Poisson {rmse_true['poisson']:.2f} mm)"
    )
    emit(args, payload, text)
