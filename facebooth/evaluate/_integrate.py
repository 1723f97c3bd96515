"""``facebooth eval integrate``: normal integration on the DiLiGenT ground-truth normal maps.

Each object folder (``normal_map.png``, ``mask.png``, ``K.txt``, ``depth_gt.npz``) is
integrated under perspective with the discontinuity-aware weighted Poisson solver and
compared with the ground-truth depth after median scaling: the mean absolute depth
error (MADE, mm), as bilateral normal integration (BiNI, Cao et al. ECCV 2022)
evaluates it. The time is the median wall time of repeated runs with BLAS limited to
one thread (``cpu_time_s``, the process CPU time, tells a loaded machine apart).
BiNI's published errors and its times on this machine are printed beside ours, with
the plain (unweighted) Poisson solve and Frankot-Chellappa as baselines.
"""

from __future__ import annotations

import time

import numpy as np

from facebooth._command import emit, progress, to_json
from facebooth._errors import CommandError, UsageError
from facebooth.bench._args import add_data, add_out, add_parser, add_repeats
from facebooth.bench._environment import benchmark_environment, describe_environment, median_time
from facebooth.evaluate._data import dataset_dir, diligent_objects

# BiNI: MADE (mm) as published; seconds as measured on this machine (issue 4)
BINI_MADE_MM = {"bear": 0.334, "cat": 0.074, "cow": 0.058, "pot1": 0.635, "pot2": 0.220}
BINI_TIME_S = {"bear": 1.1, "cat": 1.3, "cow": 0.6, "pot1": 2.8, "pot2": 1.1}
TARGET_MADE_RATIO = 1.5
TARGET_TIME_RATIO = 0.2


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "integrate",
        run,
        "DiLiGenT normal integration: depth error after median scaling, and time",
        __doc__,
    )
    add_data(p, "folder of object folders (diligent_normals)")
    p.add_argument("--objects", nargs="+", default=None, help="object names (default: all)")
    add_out(p, "write error and weight maps, JSON")
    add_repeats(p, 3, "timed runs per object (median)")
    p.add_argument("--tol", type=float, default=1e-4, help="relative residual of the solver (1e-4)")


def made_mm(depth, truth):
    """Mean absolute depth error after scaling by the median ratio truth / estimate.

    Returns the error and the scaled estimate (NaN where either map has no value).
    """
    from reconstruct import align_height

    scaled, compared = align_height(depth, truth, remove="scale")
    if not compared.any():
        raise CommandError("the estimate and the ground truth share no pixel")
    return float(np.mean(np.abs(scaled[compared] - truth[compared]))), scaled


def _edge_factor_map(shape, factors):
    """Per pixel the smallest weight factor of its four edges (1: full weight)."""
    fx, fy = factors
    m = np.ones(shape)
    m[:, :-1] = np.minimum(m[:, :-1], fx)
    m[:, 1:] = np.minimum(m[:, 1:], fx)
    m[:-1, :] = np.minimum(m[:-1, :], fy)
    m[1:, :] = np.minimum(m[1:, :], fy)
    return m


def _object_names(data, wanted):
    """The object folders under ``data`` (those ``wanted`` only, all of them known)."""
    if not data.is_dir():
        raise UsageError(f"--data {data} is not a folder")
    names = diligent_objects(data, wanted)
    if not names:
        raise CommandError(f"{data} holds no object folder (normal_map.png, mask.png, ...)")
    return names


def _adaptive_row(name, made, t, cpu, info) -> dict:
    """One object's figures of the adaptive solve, next to BiNI's where published."""
    row = {
        "made_mm": made,
        "time_s": t,
        "cpu_time_s": cpu,
        "pixels": info["pixels"],
        "cg_iterations": info["total_iterations"],
    }
    if name in BINI_MADE_MM:
        row.update(
            bini_made_mm=BINI_MADE_MM[name],
            bini_time_s=BINI_TIME_S[name],
            made_ratio_to_bini=made / BINI_MADE_MM[name],
            time_ratio_to_bini=t / BINI_TIME_S[name],
        )
        row["meets_target"] = bool(
            row["made_ratio_to_bini"] <= TARGET_MADE_RATIO
            and row["time_ratio_to_bini"] <= TARGET_TIME_RATIO
        )
    return row


def _write_maps(out, name, obj, scaled, plain, info) -> None:
    """Depth-error maps (adaptive, plain), the edge weights and the scaled depth."""
    from facebooth.outputs._images import false_colour, scalar_to_gray, write_png

    err = np.abs(scaled - obj.depth_mm)
    write_png(out / f"{name}_error.png", false_colour(err, lo=0.0, hi=1.0))
    write_png(
        out / f"{name}_error_plain.png",
        false_colour(np.abs(made_mm(plain, obj.depth_mm)[1] - obj.depth_mm), lo=0.0, hi=1.0),
    )
    factors = _edge_factor_map(obj.mask.shape, _full(info, obj.mask))
    # log scale: white = full weight, black = cut to the floor (1e-4)
    log_f = np.log10(np.maximum(factors, 1e-4))
    weight_img = scalar_to_gray(np.where(obj.mask, log_f, np.nan), lo=-4, hi=0)
    write_png(out / f"{name}_edge_weight.png", weight_img)
    write_png(out / f"{name}_depth.png", false_colour(scaled))


def _measure_object(obj, name, args, baselines):
    """The adaptive solve's row and solver information; the baselines' figures added."""
    from reconstruct import frankot_chellappa, integrate

    kw = dict(intrinsics=obj.intrinsics, tol=args.tol)

    def adaptive():
        return integrate(obj.normals, obj.mask, discontinuities="adaptive", return_info=True, **kw)

    t, (depth, info) = median_time(adaptive, repeats=args.repeats)
    cpu = _median_cpu_time(adaptive, args.repeats)
    made, scaled = made_mm(depth, obj.depth_mm)
    row = _adaptive_row(name, made, t, cpu, info)
    solver_info = {
        "solver": info["solver"],
        "implementation": info["implementation"],
        "tol": args.tol,
        "discontinuities": "adaptive",
        "reweighting_rounds": info["rounds"],
    }
    t_plain, plain = median_time(
        lambda: integrate(obj.normals, obj.mask, **kw),
        repeats=args.repeats,
    )
    baselines["poisson_smooth"][name] = {
        "made_mm": made_mm(plain, obj.depth_mm)[0],
        "time_s": t_plain,
    }
    t_fc, fc = median_time(
        lambda: frankot_chellappa(obj.normals, obj.mask, intrinsics=obj.intrinsics),
        repeats=args.repeats,
    )
    baselines["frankot_chellappa"][name] = {
        "made_mm": made_mm(fc, obj.depth_mm)[0],
        "time_s": t_fc,
    }
    if args.out is not None:
        _write_maps(args.out, name, obj, scaled, plain, info)
    return row, solver_info


def _table(objects, baselines) -> list[str]:
    lines = [
        f"{'object':8s} {'MADE mm':>8s} {'BiNI':>6s} {'ratio':>6s} {'time s':>7s} "
        f"{'BiNI s':>6s} {'ratio':>6s}  plain   FC"
    ]
    for name, row in objects.items():
        lines.append(
            f"{name:8s} {row['made_mm']:8.3f} {row.get('bini_made_mm', float('nan')):6.3f} "
            f"{row.get('made_ratio_to_bini', float('nan')):6.2f} {row['time_s']:7.3f} "
            f"{row.get('bini_time_s', float('nan')):6.2f} "
            f"{row.get('time_ratio_to_bini', float('nan')):6.3f} "
            f"{baselines['poisson_smooth'][name]['made_mm']:6.3f} "
            f"{baselines['frankot_chellappa'][name]['made_mm']:6.2f}"
        )
    return lines


def run(args):
    from capture import load_diligent_normals

    data = dataset_dir(args.data, "diligent_normals")
    names = _object_names(data, args.objects)
    objects, baselines = {}, {"poisson_smooth": {}, "frankot_chellappa": {}}
    solver_info = None
    with benchmark_environment():
        for name in progress(names, desc="objects"):
            obj = load_diligent_normals(data / name)
            objects[name], solver_info = _measure_object(obj, name, args, baselines)
    payload = {
        "objects": objects,
        "baselines": baselines,
        "targets": {
            "made_ratio_to_bini_max": TARGET_MADE_RATIO,
            "time_ratio_to_bini_max": TARGET_TIME_RATIO,
        },
        "reference": "BiNI, Cao et al., ECCV 2022: published MADE; times on this machine",
        "error_metric": "mean |s * depth - depth_gt| over pixels with both, s = median ratio",
        "solver": solver_info,
        "environment": describe_environment(),
    }
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "results.json").write_text(to_json(payload) + "\n")
    emit(args, payload, "\n".join(_table(objects, baselines)))


def _median_cpu_time(func, repeats):
    """Median process CPU time of ``func()``: what the wall time would be on an idle core."""
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        func()
        times.append(time.process_time() - t0)
    return float(np.median(times))


def _full(info, mask):
    """The edge factors of the solve, placed back on the full image grid."""
    fx, fy = info["edge_factors"]
    r0, c0 = info["offset"]
    h, w = mask.shape
    full_x = np.ones((h, w - 1))
    full_y = np.ones((h - 1, w))
    full_x[r0 : r0 + fx.shape[0], c0 : c0 + fx.shape[1]] = fx
    full_y[r0 : r0 + fy.shape[0], c0 : c0 + fy.shape[1]] = fy
    return full_x, full_y
