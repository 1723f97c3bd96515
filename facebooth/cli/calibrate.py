"""``facebooth calibrate SPHERE_FRAMESET --rig RIG --out CAL``: EBPS calibration from the sphere.

Finds the reference sphere's outline, fits each light's shading function on the monomial
basis (degree ``--degree``), tabulates the signatures (``--table-size`` normals), writes
the calibration folder and, under ``CAL/virtual``, the real and the virtual reference
image of each light side by side with their difference (the check of §5.7).

The calibration is checked before anything is written or stored: the sphere's outline
residual, each light's level and shading-fit residual, the virtual reference sphere
against the real frames and a half-sphere self-test (calibrated on one colour of a
checkerboard of the sphere's pixels, the other colour's normals looked up). A
calibration failing one is refused in one line naming the check, its figure and its
limit (exit 1); the figures of a passing one are printed, stored in its metadata and
given under ``checks`` with ``--json``.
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
    checks = cal.meta["checks"]
    if args.out is None:
        payload = {
            "calibration_id": stored_id,
            "rig": cal.rig,
            "degree": cal.degree,
            "residuals": residuals,
            "checks": checks,
        }
        emit(
            args,
            payload,
            f"stored calibration {stored_id} for rig {cal.rig!r} in the gallery\n"
            + _checks_line(checks),
        )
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
        "checks": checks,
    }
    summary = (
        f"calibration {path}: sphere at ({outline.center[0]:.2f}, {outline.center[1]:.2f}) "
        f"r={outline.radius:.2f} px; fit residuals "
        + ", ".join(f"{k} {v:.4f}" for k, v in payload["residuals"].items())
    )
    emit(args, payload, summary + "\n" + _checks_line(checks))


def _checks_line(checks: dict) -> str:
    """The passed checks' worst figures against their limits, in one line."""
    f, lim = checks["figures"], checks["limits"]
    return (
        f"checks passed: outline residual {f['outline_rms_px']:.2f} px "
        f"({100 * f['outline_rms_relative']:.2f}% of r, limit {100 * lim['outline_rms_relative']:g}%), "
        f"weakest light {min(f['light_level_relative'].values()):.2f} of the median "
        f"(at least {lim['light_level_relative']:g}), "
        f"fit residual {max(f['fit_residual_relative'].values()):.4f} (limit {lim['fit_residual_relative']:g}), "
        f"virtual sphere {max(f['virtual_rms_relative'].values()):.4f} (limit {lim['virtual_rms_relative']:g}), "
        f"half-sphere {f['half_sphere_deg']:.2f} deg (limit {lim['half_sphere_deg']:g} deg)"
    )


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
