"""``facebooth flatbed``: normal map, curvature and height of a nearly flat object.

Four scans of the object in a clamp with a glued checkerboard, turned by about 0, 90,
180 and 270 degrees (Pan and Skala's flatbed method), are registered on the board's
corners, the per-pixel least-squares normals are solved for the scanner's linear lamp,
and the mean curvature, integrability and height follow from the normal field.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from facebooth._command import add_choice, add_command, add_json_flag, emit, float_in, to_json
from facebooth._errors import UsageError


def _parse_pattern(text: str):
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(
            f"--board must be COLUMNSxROWS of inner corners, like 9x6; got {text!r}"
        ) from None
    if cols < 2 or rows < 2:
        raise UsageError(f"--board needs at least 2 inner corners each way; got {text!r}")
    return cols, rows


def _parse_roi(text: str):
    if text in ("auto", "full"):
        return text
    try:
        x, y, w, h = (int(v) for v in text.split(","))
    except ValueError:
        raise UsageError(
            f"--roi must be 'auto', 'full' or x,y,w,h in pixels; got {text!r}"
        ) from None
    return x, y, w, h


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "flatbed",
        run,
        "normal map, curvature and height of a nearly flat object from four flatbed scans",
        "Register four scans turned by about 0, 90, 180 and 270 degrees on the "
        "clamp's checkerboard, solve the normals for the scanner's linear lamp, and write the "
        "normal, curvature, integrability, residual and height maps, a mesh and report.json.",
    )
    p.add_argument("scans", nargs=4, metavar="SCAN", help="scans at 0, 90, 180 and 270 degrees")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument(
        "--alpha",
        type=float_in(0, 90, lo_open=True, hi_open=True),
        default=45.0,
        metavar="DEG",
        help="the lamp's angle to the platen in degrees (default 45); slopes scale with tan(alpha)",
    )
    p.add_argument(
        "--light-azimuth",
        type=float,
        default=90.0,
        metavar="DEG",
        help="the lamp's direction in the scan, counterclockwise from the image's right "
        "(default 90: light from the top of the scan)",
    )
    p.add_argument(
        "--board",
        default="9x6",
        metavar="COLSxROWS",
        help="inner corners of the checkerboard (default 9x6)",
    )
    p.add_argument(
        "--roi",
        default="auto",
        metavar="x,y,w,h",
        help="crop in the first scan's pixels; 'auto' (default): the largest rectangle off the "
        "board covered by all four scans; 'full': the whole scan",
    )
    p.add_argument(
        "--gamma",
        type=float_in(0, lo_open=True),
        default=1.0,
        help="make tone-curved scans linear: value ** GAMMA (about 2.2 for sRGB; default 1)",
    )
    add_choice(
        p,
        "--shadows",
        ("drop", "none"),
        "'drop' (default): leave out a scan whose lamp is behind the surface at a pixel; "
        "'none': plain least squares over all four",
    )
    p.add_argument(
        "--dpi",
        type=float_in(0, lo_open=True),
        default=None,
        help="the scan's resolution; with it the mesh is in millimetres (default: pixels)",
    )
    p.add_argument("--no-mesh", action="store_true", help="skip the mesh")
    p.add_argument("--no-height", action="store_true", help="skip the integration (height, mesh)")
    add_json_flag(p)


def run(args) -> int:
    from capture import read_scan
    from facebooth.outputs._flatbed import process_flatbed, write_flatbed_outputs

    pattern = _parse_pattern(args.board)
    roi = _parse_roi(args.roi)
    t0 = time.perf_counter()
    images = [read_scan(path, gamma=args.gamma) for path in args.scans]
    t_read = time.perf_counter() - t0
    result = process_flatbed(
        images,
        pattern_size=pattern,
        roi=roi,
        alpha_deg=args.alpha,
        light_azimuth_deg=args.light_azimuth,
        shadows=args.shadows,
        height=not args.no_height,
    )
    reg, fit = result["registered"], result["fit"]
    out = Path(args.out)
    written = write_flatbed_outputs(
        out,
        registered=reg,
        fit=fit,
        curvature=result["curvature"],
        curl=result["integrability"],
        height=result["height"],
    )
    files = written["files"]
    notes = []
    check = _azimuth_check(reg, args.alpha, args.light_azimuth)
    if not check["agrees"]:
        notes.append(
            f"the normals are most integrable with the lamp at {check['estimated_mod_180_deg']:.1f} "
            f"(or +180) degrees, not {args.light_azimuth:g}: check --light-azimuth"
        )
    mm_per_pixel = None if args.dpi is None else 25.4 / args.dpi
    if result["height"] is not None and not args.no_mesh:
        files["mesh"] = _write_mesh(out, result["height"], fit, mm_per_pixel, notes)
    if result["height"] is not None:
        files["height_exports"] = _export_height(out, result["height"], mm_per_pixel)
    residual = fit.residual[reg.mask]
    residual = residual[np.isfinite(residual)]
    valid = np.all(np.isfinite(fit.normals), axis=-1)
    report = {
        "scans": [str(s) for s in args.scans],
        "size": list(images[0].shape),
        "roi": {"x": reg.roi[0], "y": reg.roi[1], "w": reg.roi[2], "h": reg.roi[3]},
        "rotations_deg": reg.rotations_deg,
        "corner_residual_px": {
            "per_scan": reg.corner_residual_px,
            "rms": reg.corner_residual_rms_px,
        },
        "mean_rms_residual": float(residual.mean()) if residual.size else float("nan"),
        "valid_fraction": float(valid[reg.mask].mean()) if reg.mask.any() else 0.0,
        "shadowed_fraction": float((fit.dropped[valid] >= 0).mean()) if valid.any() else 0.0,
        "alpha_deg": args.alpha,
        "light_azimuth_deg": args.light_azimuth,
        "gamma": args.gamma,
        "units": {
            "height": "pixels",
            "curvature": "1/pixel",
            "mesh": "pixels" if mm_per_pixel is None else "mm",
            "mm_per_pixel": mm_per_pixel,
        },
        "board": list(pattern),
        "time_s": {"read": t_read, **result["time_s"], "write": written["write_s"]},
        "light_azimuth_check": check,
        "integrability_mean_abs_per_px": _mean_abs(result["integrability"]),
        "colour_scales": written["scales"],
        "files": files,
        "notes": notes,
    }
    (out / "report.json").write_text(to_json(report) + "\n")
    report["files"]["report"] = "report.json"
    summary = (
        f"registered 4 scans (corner residual {reg.corner_residual_rms_px:.3f} px, turns "
        + ", ".join(f"{a:.2f}" for a in reg.rotations_deg)
        + f" deg); normals on {int(valid.sum())} px, mean RMS residual "
        f"{report['mean_rms_residual']:.4f}; wrote {out}"
    )
    emit(args, json.loads(to_json(report)), summary)
    return 0


def _write_mesh(out: Path, height: np.ndarray, fit, mm_per_pixel, notes: list) -> str | None:
    """Write the height as a PLY mesh with the project's exporter, when it is installed."""
    from facebooth.outputs import _export
    from reconstruct import height_to_mesh

    s = 1.0 if mm_per_pixel is None else float(mm_per_pixel)
    albedo = fit.albedo
    top = np.nanpercentile(albedo, 99.5) if np.isfinite(albedo).any() else 1.0
    mesh = height_to_mesh(
        height * s,
        mm_per_pixel=s,
        normals=np.where(np.isfinite(fit.normals), fit.normals, np.nan),
        albedo=np.clip(np.nan_to_num(albedo / top), 0.0, 1.0),
    )
    path = out / "mesh.ply"
    _export.write_ply(path, mesh)
    return path.name


def _export_height(out: Path, height: np.ndarray, mm_per_pixel) -> dict | None:
    """16-bit, false-colour and shaded-relief pictures of the height (the project's exporter)."""
    from facebooth.outputs import _export

    s = 1.0 if mm_per_pixel is None else float(mm_per_pixel)
    paths = _export.export_height(out, height * s, mm_per_pixel=mm_per_pixel, prefix="height")
    return {k: Path(v).name for k, v in paths.items()}


def _mean_abs(values) -> float:
    v = np.abs(np.asarray(values, dtype=np.float64))
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def _azimuth_check(reg, alpha_deg: float, given_deg: float) -> dict:
    """Estimate the lamp's azimuth (mod 180) on reduced scans and compare with the given one."""
    import cv2

    from reconstruct import estimate_light_azimuth

    h, w = reg.mask.shape
    f = min(1.0, 400.0 / max(h, w))
    size = (max(16, round(w * f)), max(16, round(h * f)))
    small = np.stack([cv2.resize(s, size, interpolation=cv2.INTER_AREA) for s in reg.scans])
    mask = cv2.resize(reg.mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    est, _ = estimate_light_azimuth(small, reg.rotations_deg, alpha_deg=alpha_deg, mask=mask)
    diff = abs((est - given_deg + 90.0) % 180.0 - 90.0)
    return {"estimated_mod_180_deg": est, "given_deg": given_deg, "agrees": bool(diff <= 10.0)}
