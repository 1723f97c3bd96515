"""``facebooth bench flatbed``: accuracy and speed of the flatbed method on simulated scans.

The simulated scanner (:func:`capture.simulate_flatbed`) renders a coin-like relief with
engraving in a clamp with a printed checkerboard, turned by 90 k degrees plus a random
error and shifted a little, lit by a linear lamp at a known angle, with noise. The
figures: registration error against the true motions, angular error of the normals on
the coin, and the time of each stage, at the chosen size and on a 9-megapixel set (the
paper's size). Speed is also given as a ratio to one bilinear warp of a full scan
measured in the same run (a machine-load-independent unit). BLAS runs single-threaded.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from facebooth._command import emit, float_in, int_in, to_json
from facebooth.bench._args import add_parser, add_repeats, add_seed

TARGETS = {"registration_error_px": 0.1, "mean_angular_error_deg": 2.0, "large_total_s": 10.0}


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "flatbed",
        run,
        "flatbed normals on simulated scans: registration, angular error, timings",
        "Simulate four turned flatbed scans with ground truth and measure "
        "registration error, angular error and per-stage time (also on 9 megapixels).",
    )
    add_seed(p, "simulation seed (default 0)")
    p.add_argument(
        "--size",
        type=int_in(256),
        nargs=2,
        default=(1024, 1024),
        metavar=("H", "W"),
        help="scan size for the accuracy run (default 1024 1024)",
    )
    p.add_argument(
        "--large-megapixels",
        type=float_in(0),
        default=9.0,
        metavar="MP",
        help="size of the speed run in megapixels, square (default 9; 0 skips it)",
    )
    p.add_argument("--alpha", type=float, default=40.0, help="lamp angle in degrees (default 40)")
    p.add_argument(
        "--noise", type=float, default=0.004, help="noise standard deviation (default 0.004)"
    )
    add_repeats(p, 3, "timed repeats per stage (default 3)")
    p.add_argument(
        "--write-scans",
        metavar="DIR",
        default=None,
        help="also write the accuracy run's scans (16-bit PNG) and ground truth to DIR, "
        "ready for 'facebooth flatbed'",
    )


def _registration_error_px(estimated, true, roi) -> float:
    """Largest (over scans) RMS over the crop of the sampling-position error, in pixels."""
    x, y, w, h = roi
    step = max(1, int(np.sqrt(w * h / 250_000)))
    rr, cc = np.mgrid[y : y + h : step, x : x + w : step]
    u = np.stack([cc.ravel(), rr.ravel()], axis=1).astype(float)
    worst = 0.0
    for k in range(1, len(true)):
        d = []
        for T in (estimated[k], true[k]):
            Ai = np.linalg.inv(T[:, :2])
            d.append(u @ Ai.T - Ai @ T[:, 2])
        e = d[0] - d[1]
        worst = max(worst, float(np.sqrt(np.mean(np.sum(e * e, axis=1)))))
    return worst


def _angular_error(fit_normals, truth, mask):
    """Mean, median and 95th percentile of the angular error (degrees) on the mask."""
    from reconstruct import angular_error

    ang = angular_error(fit_normals, truth)
    a = ang[mask & np.isfinite(ang)]
    return {
        "mean": float(a.mean()),
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "pixels": int(a.size),
    }


def _time_stages(sim, args, repeats):
    from capture import register_scans
    from facebooth.bench._environment import median_time
    from reconstruct import flatbed_normals, mean_curvature

    t_reg, reg = median_time(
        lambda: register_scans(list(sim.scans), pattern_size=sim.pattern_size),
        repeats=repeats,
        warmup=0,
    )

    def normals():
        return flatbed_normals(
            reg.scans,
            reg.rotations_deg,
            alpha_deg=sim.alpha_deg,
            light_azimuth_deg=sim.light_azimuth_deg,
            mask=reg.mask,
        )

    t_nrm, fit = median_time(normals, repeats=repeats, warmup=0)
    t_curv, _ = median_time(lambda: mean_curvature(fit.normals), repeats=repeats, warmup=0)
    return reg, fit, {"register": t_reg, "normals": t_nrm, "curvature": t_curv}


def _warp_baseline(image, repeats):
    import cv2

    from facebooth.bench._environment import median_time

    H, W = image.shape
    M = cv2.getRotationMatrix2D((W / 2.0, H / 2.0), 90.3, 1.0)
    t, _ = median_time(
        lambda: cv2.warpAffine(image, M, (W, H), flags=cv2.INTER_LINEAR), repeats=repeats
    )
    return t


def _accuracy(sim, reg, fit):
    x, y, w, h = reg.roi
    sl = (slice(y, y + h), slice(x, x + w))
    coin = sim.object_mask[sl] & reg.mask
    return {
        "registration_error_px": _registration_error_px(reg.transforms, sim.transforms, reg.roi),
        "angular_error_deg": _angular_error(fit.normals, sim.normals[sl], coin),
        "angular_error_roi_deg": _angular_error(fit.normals, sim.normals[sl], reg.mask),
        "rotation_error_deg": float(np.max(np.abs(reg.rotations_deg - sim.rotations_deg))),
        "corner_residual_px": reg.corner_residual_rms_px,
    }


def _height_error(sim, reg, fit) -> dict:
    """Integrate the normals with the project's integrator; compare with the true height.

    Both heights are taken relative to their mean over the integrated pixels; the error is
    reported in pixels and relative to the relief's range on the coin.
    """
    from reconstruct import integrate

    x, y, w, h = reg.roi
    truth = sim.height[y : y + h, x : x + w]
    t0 = time.perf_counter()
    z = integrate(fit.normals, np.all(np.isfinite(fit.normals), axis=-1))
    elapsed = time.perf_counter() - t0
    ok = np.isfinite(z)
    err = (z - z[ok].mean()) - (truth - truth[ok].mean())
    coin = ok & sim.object_mask[y : y + h, x : x + w]
    span = float(np.ptp(truth[coin])) if coin.any() else float("nan")
    mae = float(np.abs(err[ok]).mean())
    return {
        "mean_abs_error_px": mae,
        "relief_range_px": span,
        "relative_error": mae / span if span > 0 else float("nan"),
        "time_s": elapsed,
    }


def _write_scans(sim, folder: Path) -> dict:
    from capture import write_scan

    folder.mkdir(parents=True, exist_ok=True)
    names = []
    for k, angle in enumerate((0, 90, 180, 270)):
        name = f"scan_{angle:03d}.png"
        write_scan(folder / name, sim.scans[k])
        names.append(name)
    np.savez_compressed(
        folder / "truth.npz",
        normals=sim.normals.astype(np.float32),
        height=sim.height.astype(np.float32),
        albedo=sim.albedo.astype(np.float32),
        object_mask=sim.object_mask,
        board_mask=sim.board_mask,
        transforms=sim.transforms,
    )
    truth = {
        "scans": names,
        "rotations_deg": sim.rotations_deg,
        "alpha_deg": sim.alpha_deg,
        "light_azimuth_deg": sim.light_azimuth_deg,
        "board": list(sim.pattern_size),
        "noise": sim.noise,
        "command": "facebooth flatbed "
        + " ".join(str(folder / n) for n in names)
        + f" --alpha {sim.alpha_deg:g} --light-azimuth {sim.light_azimuth_deg:g}"
        + f" --board {sim.pattern_size[0]}x{sim.pattern_size[1]} --out OUT",
    }
    (folder / "truth.json").write_text(to_json(truth) + "\n")
    return truth


def run(args) -> int:
    from capture import simulate_flatbed
    from facebooth.bench._environment import benchmark_environment, describe_environment

    H, W = args.size
    with benchmark_environment(1):
        t0 = time.perf_counter()
        sim = simulate_flatbed((H, W), alpha_deg=args.alpha, noise=args.noise, seed=args.seed)
        t_sim = time.perf_counter() - t0
        reg, fit, times = _time_stages(sim, args, args.repeats)
        baseline = _warp_baseline(sim.scans[1], args.repeats)
        result = {
            "size": [H, W],
            **_accuracy(sim, reg, fit),
            "time_s": times,
            "height": _height_error(sim, reg, fit),
            # flatbed_normals' and mean_curvature's default kernels
            "implementation": "numba",
            "baseline": {"name": "cv2.warpAffine bilinear of one scan", "time_s": baseline},
            "ratio_to_baseline": {k: v / baseline for k, v in times.items()},
            "simulation": {
                "seed": args.seed,
                "alpha_deg": sim.alpha_deg,
                "noise": sim.noise,
                "rotations_deg": sim.rotations_deg,
                "board": list(sim.pattern_size),
                "time_s": t_sim,
            },
        }
        if args.write_scans:
            result["written"] = _write_scans(sim, Path(args.write_scans))
        del sim, reg, fit
        if args.large_megapixels > 0:
            side = int(round(np.sqrt(args.large_megapixels * 1e6)))
            big = simulate_flatbed(
                (side, side), alpha_deg=args.alpha, noise=args.noise, seed=args.seed
            )
            reg, fit, times = _time_stages(big, args, 1)
            baseline = _warp_baseline(big.scans[1], 3)
            total = sum(times.values())
            result["large"] = {
                "size": [side, side],
                "megapixels": side * side / 1e6,
                **_accuracy(big, reg, fit),
                "time_s": {**times, "total": total},
                "baseline": {"name": "cv2.warpAffine bilinear of one scan", "time_s": baseline},
                "ratio_to_baseline": {"total": total / baseline},
            }
            del big, reg, fit
    result["targets"] = TARGETS
    result["meets_targets"] = {
        "registration_error_px": result["registration_error_px"]
        <= TARGETS["registration_error_px"],
        "mean_angular_error_deg": result["angular_error_deg"]["mean"]
        <= TARGETS["mean_angular_error_deg"],
    }
    if "large" in result:
        result["meets_targets"]["large_total_s"] = (
            result["large"]["time_s"]["total"] <= TARGETS["large_total_s"]
        )
    result["environment"] = describe_environment(1)
    lines = [
        f"flatbed {H}x{W}: registration error {result['registration_error_px']:.4f} px, "
        f"angular error mean {result['angular_error_deg']['mean']:.2f} deg "
        f"(median {result['angular_error_deg']['median']:.2f})",
        "  time: " + ", ".join(f"{k} {v:.3f} s" for k, v in result["time_s"].items()),
        f"  height: mean abs error {result['height']['mean_abs_error_px']:.3f} px on a "
        f"{result['height']['relief_range_px']:.2f} px relief",
    ]
    if "large" in result:
        lg = result["large"]
        lines.append(
            f"  {lg['megapixels']:.1f} MP: total {lg['time_s']['total']:.2f} s ("
            + ", ".join(f"{k} {v:.2f}" for k, v in lg["time_s"].items() if k != "total")
            + f"), registration error {lg['registration_error_px']:.4f} px"
        )
    if args.write_scans:
        lines.append(f"  scans written; try: {result['written']['command']}")
    emit(args, json.loads(to_json(result)), "\n".join(lines))
    return 0
