"""``facebooth bench register``: does motion registration give back the motion-free normals?

For each seeded synthetic walker, the same pass is rendered twice: standing still, and
moving at a constant velocity drawn uniformly up to ``--max-shift`` pixels and
``--max-scale`` scale change per frame (10 ms). EBPS normals (calibrated on the reference
sphere of the same rig) are computed from

- ``static``: the motion-free frames, ambient subtracted;
- ``unregistered``: the moving frames, ambient subtracted as they are;
- ``registered``: the moving frames registered with :func:`capture.register_frames`
  (high-pass features, constant-velocity model, the dark frame warped too) and
  :func:`capture.apply_registration` (with the inverse-square irradiance correction for
  the approach to the lights), then ambient subtracted;
- ``registered_no_irradiance``: the same without the irradiance correction;
- ``true_warps``: the moving frames warped with the true motion, irradiance corrected
  the same way (the best this registration could do; what remains is the physics of
  moving under near lights: light directions change, cast shadows move);
- ``intensity``: registered with plain intensity alignment (the baseline that the
  change of light misleads).

The acceptance figure is ``ratio_registered_to_static``: mean angular error on the true
face mask after registration over that of the motion-free walker (target <= 1.15),
given as the mean over walkers and the worst walker; ``ratio_true_warps_to_static``
is the floor that the physics of moving under near lights leaves to any registration.
Speed: registration time per frame, as a ratio to the PHOTOFACE 2010 analytic normals of
one frame set measured in the same run, BLAS on one thread.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from facebooth._command import add_count, emit, float_in, progress
from facebooth.bench._args import add_out, add_parser, add_repeats, add_seed

TARGET_RATIO = 1.15


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "register",
        run,
        "motion registration of synthetic walkers: EBPS error against motion-free renders",
        "Render synthetic walkers with and without motion, register the moving "
        "frames and compare the EBPS angular error with the motion-free walker's.",
    )
    add_count(p, "--walkers", 4, "number of walkers (default 4)")
    add_seed(p, "booth and motion seed (default 0)")
    p.add_argument(
        "--max-shift",
        type=float_in(0, 20),
        default=3.0,
        metavar="PX",
        help="largest translation per frame in pixels (default 3)",
    )
    p.add_argument(
        "--max-scale",
        type=float_in(0, 0.05),
        default=0.01,
        metavar="FRACTION",
        help="largest scale change per frame (default 0.01: 1 %%)",
    )
    add_repeats(p, 3, "timed repeats (default 3)")
    add_out(p, "also write angular-error PNGs to DIR", metavar="DIR")


def _true_warps(rig, params, n):
    """Warps (n + 1, 2, 3) of the synthetic booth's motion, lit frames then the dark."""
    d = params["distance_m"]
    f = rig.focal_px
    cx, cy = rig.principal_point
    vel = np.asarray(params["velocity_m_per_frame"], dtype=float)
    out = []
    for k in range(n + 1):
        sh = k * vel
        dn = d - sh[2]
        s = d / dn
        out.append([[s, 0.0, cx - s * cx + f * sh[0] / dn], [0.0, s, cy - s * cy - f * sh[1] / dn]])
    return np.asarray(out)


def _warp_error_px(est, true, mask):
    """RMS over the mask's pixels of the distance between estimated and true warps."""
    rows, cols = np.nonzero(mask)
    pts = np.stack([cols, rows], axis=1).astype(float)
    errs = []
    for e, t in zip(est, true, strict=True):
        d = pts @ (e[:, :2] - t[:, :2]).T + (e[:, 2] - t[:, 2])
        errs.append(float(np.sqrt(np.mean(np.sum(d * d, axis=1)))))
    return errs


def _angular_error(normals, truth, valid):
    """Mean angular error (degrees) on the face, the error map and the face's coverage."""
    from reconstruct import angular_error

    ok = truth.face_mask & valid & np.all(np.isfinite(normals), axis=2)
    err = np.full(truth.face_mask.shape, np.nan)
    err[ok] = angular_error(normals[ok], truth.normals[ok])
    return float(np.nanmean(err)), err, float(ok.sum() / max(int(truth.face_mask.sum()), 1))


def _calibration(booth):
    """EBPS calibrated on the booth's reference sphere, ambient subtracted."""
    from capture import subtract_ambient
    from reconstruct import calibrate_sphere

    rig = booth.rig
    sphere, sphere_truth = booth.render_sphere()
    sphere_free, _ = subtract_ambient(sphere)
    return calibrate_sphere(
        sphere_free.frames,
        center=sphere_truth.extra["centre_px"],
        radius=sphere_truth.extra["radius_px"],
        focal=rig.focal_px,
        principal_point=rig.principal_point,
        rig=rig.name,
        light_ids=rig.light_ids,
    )


def _motion(booth, rng, args, subject, session):
    """The still session's parameters and a moving copy: a random constant velocity."""
    rig = booth.rig
    p0 = booth.session_parameters(subject, session, motion=False)
    d = p0["distance_m"]
    shift = args.max_shift * np.sqrt(rng.uniform())
    angle = rng.uniform(0, 2 * np.pi)
    scale = rng.uniform(0.0, args.max_scale)
    px = shift * np.array([np.cos(angle), np.sin(angle)])
    pm = dict(p0)
    # 1 px = d / f metres; coming closer by d * s per frame scales by ~(1 + s).
    pm["velocity_m_per_frame"] = [
        float(px[0] * d / rig.focal_px),
        float(-px[1] * d / rig.focal_px),
        float(d * scale),
    ]
    return p0, pm, px, scale


def _oracle(true, n, moving):
    """A registration holding the true warps (the best any registration could do)."""
    from capture._register import Registration

    return Registration(
        warps=true[:n],
        reference=0,
        shape=moving.shape,
        method="truth",
        residual_before=np.zeros(n),
        residual_after=np.zeros(n),
        iterations=np.zeros(n, dtype=int),
        converged=np.ones(n, dtype=bool),
        overlap=np.ones(n),
        dark_warp=true[n],
    )


def _cases(still, moving, reg, plain, oracle):
    """The ambient-free frames of every case of the module's docstring."""
    from capture import apply_registration, subtract_ambient

    def free(fs):
        return subtract_ambient(fs)[0].frames

    return {
        "static": free(still),
        "unregistered": free(moving),
        "registered": free(apply_registration(moving, reg)),
        "registered_no_irradiance": free(apply_registration(moving, reg, irradiance="none")),
        "true_warps": free(apply_registration(moving, oracle)),
        "intensity": free(apply_registration(moving, plain)),
    }


def _walker(booth, cal, rng, args, subject, session):
    """Render, register and measure one walker: its row, error maps and moving frames."""
    from capture import register_frames
    from reconstruct import ebps_normals

    p0, pm, px, scale = _motion(booth, rng, args, subject, session)
    still, truth = booth.render_walker(subject, session, params=p0)
    moving, _ = booth.render_walker(subject, session, params=pm)
    n = moving.n_lights
    t0 = time.perf_counter()
    reg = register_frames(moving)
    t_reg = time.perf_counter() - t0
    plain = register_frames(moving, method="intensity")
    true = _true_warps(booth.rig, pm, n)
    errors, maps, coverage = {}, {}, {}
    for name, frames in _cases(still, moving, reg, plain, _oracle(true, n, moving)).items():
        res = ebps_normals(frames, cal, mask=truth.face_mask)
        errors[name], maps[name], coverage[name] = _angular_error(res.normals, truth, res.valid)
    est = list(reg.warps) + [reg.dark_warp]
    warp_err = _warp_error_px(est[1:], list(true[1:]), truth.face_mask)
    row = {
        "subject": subject,
        "session": session,
        "shift_px_per_frame": [float(px[0]), float(px[1])],
        "scale_per_frame": float(scale),
        "mean_angular_error_deg": errors,
        "face_coverage": coverage,
        "ratio_registered_to_static": errors["registered"] / errors["static"],
        "ratio_true_warps_to_static": errors["true_warps"] / errors["static"],
        "registration_error_px": {
            "frames": warp_err[: n - 1],
            "dark": warp_err[n - 1],
        },
        "frames_in_fit": reg.meta.get("frames_in_fit"),
        "register_time_s_first_call": t_reg,
    }
    return row, maps, truth, moving, (reg.method, reg.meta["model"])


def _timing(moving, rig, repeats):
    """Registration time per frame (feature and intensity), and PHOTOFACE normals' time."""
    from capture import register_frames, subtract_ambient
    from facebooth.bench._environment import median_time
    from reconstruct import photoface_normals

    n = moving.n_lights
    t_ours, _ = median_time(lambda fs=moving: register_frames(fs), repeats=repeats)
    t_plain, _ = median_time(
        lambda fs=moving: register_frames(fs, method="intensity"),
        repeats=repeats,
    )
    free = subtract_ambient(moving)[0].frames
    dirs = rig.nominal_light_directions()
    t_pf, _ = median_time(
        lambda f=free, dd=dirs: photoface_normals(f, dd, rig.light_intensities),
        repeats=repeats,
    )
    per = max(n - 1, 1)
    return {
        "register_per_frame": t_ours / per,
        "intensity_per_frame": t_plain / per,
        "photoface2010_normals": t_pf,
    }


def _payload(args, booth, walkers, timing, method_model):
    from facebooth.bench._environment import describe_environment

    ratios = np.array([w["ratio_registered_to_static"] for w in walkers])
    oracle_ratios = np.array([w["ratio_true_warps_to_static"] for w in walkers])
    frame_errs = np.concatenate([w["registration_error_px"]["frames"] for w in walkers])
    method, model = method_model
    return {
        "size": list(booth.rig.image_size[::-1]),
        "walkers": len(walkers),
        "seed": args.seed,
        "max_shift_px": args.max_shift,
        "max_scale": args.max_scale,
        "method": method,
        "model": model,
        "mean_angular_error_deg": {
            name: float(np.mean([w["mean_angular_error_deg"][name] for w in walkers]))
            for name in walkers[0]["mean_angular_error_deg"]
        },
        "ratio_registered_to_static": {
            "mean": float(ratios.mean()),
            "max": float(ratios.max()),
            "target": TARGET_RATIO,
            "meets_target_mean": bool(ratios.mean() <= TARGET_RATIO),
            "meets_target_every_walker": bool(ratios.max() <= TARGET_RATIO),
        },
        "ratio_true_warps_to_static": {
            "mean": float(oracle_ratios.mean()),
            "max": float(oracle_ratios.max()),
        },
        "registration_error_px": {
            "mean": float(frame_errs.mean()),
            "max": float(frame_errs.max()),
            "dark_mean": float(np.mean([w["registration_error_px"]["dark"] for w in walkers])),
        },
        "time_s": timing,
        "ratio_register_per_frame_to_photoface2010": timing["register_per_frame"]
        / timing["photoface2010_normals"],
        "per_walker": walkers,
        "environment": describe_environment(),
    }


def _summary_text(args, payload) -> str:
    ratio = payload["ratio_registered_to_static"]
    warp = payload["registration_error_px"]
    return (
        f"{payload['walkers']} walkers, up to {args.max_shift:g} px and "
        f"{100 * args.max_scale:g} % per frame\n"
        + "  mean angular error (deg): "
        + ", ".join(f"{k} {v:.2f}" for k, v in payload["mean_angular_error_deg"].items())
        + f"\n  registered / static: mean {ratio['mean']:.3f}, max {ratio['max']:.3f} "
        f"(target <= {TARGET_RATIO}); true warps / static: mean "
        f"{payload['ratio_true_warps_to_static']['mean']:.3f}\n"
        f"  registration error: mean {warp['mean']:.3f} px, max {warp['max']:.3f} px\n"
        f"  register {1000 * payload['time_s']['register_per_frame']:.1f} ms/frame "
        f"({payload['ratio_register_per_frame_to_photoface2010']:.2f}x PHOTOFACE normals)"
    )


def run(args):
    from capture import SyntheticBooth
    from facebooth.bench._environment import benchmark_environment

    booth = SyntheticBooth(seed=args.seed)
    rng = np.random.default_rng(np.random.SeedSequence([args.seed, 4, 2]))
    walkers, timing = [], None
    with benchmark_environment():
        cal = _calibration(booth)
        for i in progress(range(args.walkers), total=args.walkers, desc="walkers"):
            row, maps, truth, moving, method_model = _walker(booth, cal, rng, args, i, 1)
            walkers.append(row)
            if args.out:
                _write_maps(Path(args.out), i, maps, truth.face_mask)
            if timing is None:
                timing = _timing(moving, booth.rig, args.repeats)
    payload = _payload(args, booth, walkers, timing, method_model)
    emit(args, payload, _summary_text(args, payload))
    return 0


def _write_maps(out: Path, index: int, maps: dict, face) -> None:
    from facebooth.outputs._images import false_colour, write_png

    rows, cols = np.nonzero(face)
    h, w = face.shape
    r0, r1 = max(int(rows.min()) - 8, 0), min(int(rows.max()) + 9, h)
    c0, c1 = max(int(cols.min()) - 8, 0), min(int(cols.max()) + 9, w)
    panels = [false_colour(maps[k][r0:r1, c0:c1], lo=0.0, hi=20.0) for k in maps]
    write_png(out / f"walker{index:02d}_angular_error_0-20deg.png", np.hstack(panels))
    (out / "README.txt").write_text(
        "walkerNN_angular_error_0-20deg.png: EBPS angular error on the face (0 to 20 degrees,"
        " viridis), left to right: " + ", ".join(maps) + "\n"
    )
