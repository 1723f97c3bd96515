"""``facebooth calibrate SPHERE_FRAMESET --rig RIG --out CAL``: EBPS calibration from the sphere.

Finds the reference sphere's outline, fits each light's shading function on the monomial
basis (degree ``--degree``), tabulates the signatures (``--table-size`` normals), writes
the calibration folder and, under ``CAL/virtual``, the real and the virtual reference
image of each light side by side with their difference (the check of §5.7).
"""

from __future__ import annotations

import numpy as np

from facebooth._command import add_json_flag, emit
from facebooth._errors import UsageError
from facebooth.cli._db import add_db_flag


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="calibrate EBPS from frames of the reference sphere", description=__doc__
    )
    p.add_argument("frameset", help="frame-set folder of the reference sphere")
    p.add_argument("--rig", required=True, help="rig name (built-in) or rig file")
    p.add_argument("--out", default=None, help="calibration folder to write")
    add_db_flag(p)
    p.add_argument(
        "--store",
        action="store_true",
        help="store the calibration in the gallery (--db) as the rig's active one",
    )
    p.add_argument("--degree", type=int, default=6, help="monomial basis degree (default 6)")
    p.add_argument("--table-size", type=int, default=10000, help="signature table size")
    p.add_argument("--albedo", type=float, default=1.0, help="albedo of the sphere (default 1)")
    p.add_argument("--rim", type=float, default=0.04, help="excluded rim band (fraction of r)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing calibration")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args):
    from capture import load_frameset, load_rig
    from facebooth.booth._calibrate import calibrate_rig
    from facebooth.booth._calibration_io import save_calibration
    from facebooth.booth._services import store_calibration
    from facebooth.cli._db import open_gallery
    from facebooth.outputs._images import false_colour, scalar_to_gray, write_png
    from reconstruct import render_virtual_sphere, sphere_normals

    if args.degree < 1:
        raise UsageError(f"--degree must be >= 1; got {args.degree}")
    if args.table_size < 100:
        raise UsageError(f"--table-size must be >= 100; got {args.table_size}")
    if args.out is None and not args.store:
        raise UsageError("give --out CAL (a calibration folder) or --store (the gallery), or both")
    rig = load_rig(args.rig)
    fs = load_frameset(args.frameset)
    cal, outline, frames = calibrate_rig(
        fs,
        rig,
        degree=args.degree,
        table_size=args.table_size,
        albedo=args.albedo,
        rim=args.rim,
        source=str(args.frameset),
    )
    stored_id = None
    if args.store:
        with open_gallery(args, create=True) as gallery:
            stored_id = store_calibration(gallery, cal)
    if args.out is None:
        payload = {
            "calibration_id": stored_id,
            "rig": cal.rig,
            "degree": cal.degree,
            "residuals": dict(zip(fs.light_ids, cal.residuals.tolist(), strict=True)),
        }
        emit(args, payload, f"stored calibration {stored_id} for rig {cal.rig!r} in the gallery")
        return 0
    path = save_calibration(cal, args.out, overwrite=args.overwrite)
    normals = sphere_normals(
        frames.shape[1:],
        outline.center,
        outline.radius,
        focal=rig.focal_px,
        principal_point=rig.principal_point,
    )
    virtual = render_virtual_sphere(cal.coefficients, cal.degree, normals, albedo=args.albedo)
    inside = np.all(np.isfinite(normals), axis=2)
    rel_err = []
    for i, lid in enumerate(fs.light_ids):
        hi = float(np.percentile(frames[i][inside], 99.5))
        real = np.where(inside, frames[i], np.nan)
        diff = np.where(inside, np.abs(frames[i] - virtual[i]), np.nan)
        side = np.concatenate(
            [scalar_to_gray(real, lo=0, hi=hi), scalar_to_gray(virtual[i], lo=0, hi=hi)], axis=1
        )
        write_png(path / "virtual" / f"{lid}_real_virtual.png", side)
        write_png(path / "virtual" / f"{lid}_difference.png", false_colour(diff, lo=0, hi=0.1 * hi))
        rel_err.append(float(np.nanmean(diff[inside]) / max(np.mean(frames[i][inside]), 1e-12)))
    payload = {
        "calibration": str(path),
        "calibration_id": stored_id,
        "rig": cal.rig,
        "degree": cal.degree,
        "table_size": int(cal.table_normals.shape[0]),
        "sphere": {
            "center": list(outline.center),
            "radius_px": outline.radius,
            "rms_px": outline.rms,
        },
        "fit_pixels": cal.sphere["n_pixels"],
        "residuals": dict(zip(fs.light_ids, cal.residuals.tolist(), strict=True)),
        "virtual_mean_relative_error": dict(zip(fs.light_ids, rel_err, strict=True)),
    }
    summary = (
        f"calibration {path}: sphere at ({outline.center[0]:.2f}, {outline.center[1]:.2f}) "
        f"r={outline.radius:.2f} px; fit residuals "
        + ", ".join(f"{k} {v:.4f}" for k, v in payload["residuals"].items())
    )
    emit(args, payload, summary)
