"""``facebooth calibrate SPHERE_FRAMESET --rig RIG --out CAL``: EBPS calibration from the sphere.

Finds the reference sphere's outline, fits each light's shading function on the monomial
basis (degree ``--degree``), tabulates the signatures (``--table-size`` normals), writes
the calibration folder and, under ``CAL/virtual``, the real and the virtual reference
image of each light side by side with their difference (the check of §5.7).
"""

from __future__ import annotations

import numpy as np

from facebooth._command import add_command, add_count, add_json_flag, emit
from facebooth._errors import UsageError
from facebooth.cli._db import add_db_flag


def register(subparsers) -> None:
    p = add_command(
        subparsers, "calibrate", run, "calibrate EBPS from frames of the reference sphere", __doc__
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
    add_count(p, "--degree", 6, "monomial basis degree (default 6)")
    add_count(p, "--table-size", 10000, "signature table size", least=100)
    p.add_argument("--albedo", type=float, default=1.0, help="albedo of the sphere (default 1)")
    p.add_argument("--rim", type=float, default=0.04, help="excluded rim band (fraction of r)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing calibration")
    add_json_flag(p)


def run(args):
    from capture import load_frameset, load_rig
    from facebooth.booth import Booth
    from facebooth.booth._calibrate import calibrate_rig
    from facebooth.booth._calibration_io import save_calibration

    if args.out is None and not args.store:
        raise UsageError("give --out CAL (a calibration folder) or --store (the gallery), or both")
    if args.out is not None and not args.overwrite:  # before the work, and before --store
        from pathlib import Path

        from facebooth.booth._calibration_io import META

        if (Path(args.out) / META).exists():
            raise FileExistsError(
                f"--out {args.out} already holds a calibration: use --overwrite to replace it"
            )
    rig = load_rig(args.rig)
    fs = load_frameset(args.frameset, rig=rig)  # images of another size: refused by header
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
        with Booth(args.db, rig=rig, need_models=False, create=True, migrate=True) as booth:
            stored_id = booth.store_calibration(cal)
    residuals = dict(zip(fs.light_ids, cal.residuals.tolist(), strict=True))
    if args.out is None:
        payload = {
            "calibration_id": stored_id,
            "rig": cal.rig,
            "degree": cal.degree,
            "residuals": residuals,
        }
        emit(args, payload, f"stored calibration {stored_id} for rig {cal.rig!r} in the gallery")
        return 0
    path = save_calibration(cal, args.out, overwrite=args.overwrite)
    check = _write_virtual_sphere(cal, outline, frames, rig, fs.light_ids, path, args.albedo)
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
        "residuals": residuals,
        "virtual_mean_relative_error": dict(
            zip(fs.light_ids, check.mean_relative_error.tolist(), strict=True)
        ),
    }
    summary = (
        f"calibration {path}: sphere at ({outline.center[0]:.2f}, {outline.center[1]:.2f}) "
        f"r={outline.radius:.2f} px; fit residuals "
        + ", ".join(f"{k} {v:.4f}" for k, v in payload["residuals"].items())
    )
    emit(args, payload, summary)


def _write_virtual_sphere(cal, outline, frames, rig, light_ids, path, albedo):
    """``CAL/virtual``: each light's real and virtual sphere side by side, and their difference."""
    from facebooth.booth._calibrate import virtual_sphere_check
    from facebooth.outputs._images import false_colour, scalar_to_gray, write_png

    check = virtual_sphere_check(cal, outline, frames, rig, albedo=albedo)
    for i, lid in enumerate(light_ids):
        hi = float(check.top[i])
        real = np.where(check.inside, frames[i], np.nan)
        side = np.concatenate(
            [scalar_to_gray(real, lo=0, hi=hi), scalar_to_gray(check.virtual[i], lo=0, hi=hi)],
            axis=1,
        )
        write_png(path / "virtual" / f"{lid}_real_virtual.png", side)
        write_png(
            path / "virtual" / f"{lid}_difference.png",
            false_colour(check.difference[i], lo=0, hi=0.1 * hi),
        )
    return check
