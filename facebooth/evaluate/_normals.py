"""``facebooth eval normals --data DIR``: EBPS normals on real images with ground truth.

DiLiGenT ball (``diligent_ball/ballPNG``): the ball is a sphere of its own material, so
its pixels are split into an interleaved checkerboard of 8 x 8 blocks; EBPS is
calibrated on one colour (the outline from the mask, orthographic normals) and measured
on the other against ``Normal_gt.mat``, next to Woodham least squares with the given
light directions and intensities on the same pixels. (A left/right split would ask the
shading model to extrapolate: the test normals must lie in the calibrated range.)

Seitz's images (``seitz_psm``): the same held-out test on the gray sphere, then a
calibration on the whole gray sphere reconstructs cat, horse and buddha; with ``--out``
their normal maps are saved (npz and PNG).

Data sets that are not under DIR are skipped with a note.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facebooth._command import emit
from facebooth.bench._args import add_data, add_out, add_parser

TARGETS_DEG = {"diligent_ball": 2.0, "seitz_gray": 1.5}


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "normals",
        run,
        "EBPS normal accuracy on DiLiGenT ball and Seitz's gray sphere",
        __doc__,
    )
    add_data(p, "folder holding the data sets (default: shared)", type=None)
    add_out(p, "folder for normal maps (npz + PNG)", type=None)
    p.add_argument("--block", type=int, default=8, help="checkerboard block in pixels")


def angles_deg(a, b) -> np.ndarray:
    """Angles in degrees between normals of shape (..., 3) (:func:`reconstruct.angular_error`)."""
    from reconstruct import angular_error

    return angular_error(a, b)


def half_sphere_test(frames, mask, truth=None, *, block=8, rim=0.04, **calib):
    """Calibrate on one checkerboard colour of a sphere, reconstruct the other.

    Returns (errors in degrees on the test pixels, test mask, EBPS result); ``truth``
    defaults to the normals of the sphere fitted to ``mask``.
    """
    from reconstruct import (
        calibrate_sphere,
        checkerboard,
        ebps_normals,
        find_sphere,
        sphere_normals,
    )

    outline = find_sphere(frames, mask=mask)
    h, w = mask.shape
    if truth is None:
        truth = sphere_normals((h, w), outline.center, outline.radius)
    cb = checkerboard((h, w), block)
    cal = calibrate_sphere(
        frames,
        center=outline.center,
        radius=outline.radius,
        fit_mask=cb & mask,
        rim=rim,
        **calib,
    )
    rows, cols = np.mgrid[0:h, 0:w]
    inner = np.hypot(cols - outline.center[0], rows - outline.center[1]) < outline.radius * (
        1 - rim
    )
    test = ~cb & mask & inner & np.all(np.isfinite(truth), axis=2)
    res = ebps_normals(frames, cal, mask=test)
    ok = test & res.valid
    return angles_deg(res.normals[ok], truth[ok]), ok, res


def eval_diligent_ball(folder, *, block=8) -> dict:
    from capture import load_diligent
    from reconstruct import woodham_normals

    d = load_diligent(folder)
    err, ok, res = half_sphere_test(d.frames, d.mask, d.normals, block=block)
    wn, _ = woodham_normals(d.frames, d.light_directions)
    werr = angles_deg(wn[ok], d.normals[ok])
    mask_gt = d.mask & np.all(np.isfinite(d.normals), axis=2)
    return {
        "ebps_half_sphere_deg": float(err.mean()),
        "ebps_half_sphere_median_deg": float(np.median(err)),
        "woodham_deg": float(np.nanmean(werr)),
        "woodham_whole_ball_deg": float(np.nanmean(angles_deg(wn[mask_gt], d.normals[mask_gt]))),
        "test_pixels": int(ok.sum()),
        "marked_pixels": int(res.marked.sum()),
        "target_deg": TARGETS_DEG["diligent_ball"],
    }


def eval_seitz(root, *, block=8, out=None) -> dict:
    from capture import load_seitz
    from facebooth.outputs._images import normals_to_rgb, write_png
    from reconstruct import calibrate_sphere, ebps_normals, find_sphere

    gray = load_seitz(root, "gray")
    sat = 0.99
    err, ok, _ = half_sphere_test(gray.frames, gray.mask, block=block, saturation=sat)
    result = {
        "ebps_half_sphere_deg": float(err.mean()),
        "ebps_half_sphere_median_deg": float(np.median(err)),
        "test_pixels": int(ok.sum()),
        "target_deg": TARGETS_DEG["seitz_gray"],
        "objects": {},
    }
    outline = find_sphere(gray.frames, mask=gray.mask)
    cal = calibrate_sphere(
        gray.frames,
        center=outline.center,
        radius=outline.radius,
        saturation=sat,
        rig="seitz-psm",
        meta={"source": "seitz_psm/gray"},
    )
    for name in ("cat", "horse", "buddha"):
        if not (Path(root) / name).is_dir():
            result["objects"][name] = {"skipped": "not found"}
            continue
        obj = load_seitz(root, name)
        res = ebps_normals(obj.frames, cal, mask=obj.mask)
        entry = {
            "valid_pixels": int(res.valid.sum()),
            "marked_pixels": int(res.marked.sum()),
            "residual_median": float(np.nanmedian(res.residual)),
        }
        if out is not None:
            o = Path(out) / "seitz"
            o.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(o / f"{name}_normals.npz", normals=res.normals.astype(np.float32))
            write_png(o / f"{name}_normals.png", normals_to_rgb(res.normals))
            entry["normals_png"] = str(o / f"{name}_normals.png")
        result["objects"][name] = entry
    return result


def run(args):
    from facebooth._errors import UsageError
    from facebooth.evaluate._data import datasets_root

    root = Path(args.data) if args.data else datasets_root()
    if root is None or not root.is_dir():
        raise UsageError(f"data folder not found: {args.data or '(none: set FACEBOOTH_DATA)'}")
    payload: dict = {"data": str(root), "notes": []}
    ball = root / "diligent_ball" / "ballPNG"
    if ball.is_dir():
        payload["diligent_ball"] = eval_diligent_ball(ball, block=args.block)
    else:
        payload["notes"].append(f"diligent_ball skipped: {ball} not found")
    seitz = root / "seitz_psm"
    if seitz.is_dir():
        payload["seitz_gray"] = eval_seitz(seitz, block=args.block, out=args.out)
    else:
        payload["notes"].append(f"seitz_psm skipped: {seitz} not found")
    lines = []
    if "diligent_ball" in payload:
        d = payload["diligent_ball"]
        lines.append(
            f"DiLiGenT ball half-sphere: EBPS {d['ebps_half_sphere_deg']:.2f} deg "
            f"(target <= 2.0), Woodham {d['woodham_deg']:.2f} deg on the same pixels"
        )
    if "seitz_gray" in payload:
        lines.append(
            f"Seitz gray half-sphere: EBPS {payload['seitz_gray']['ebps_half_sphere_deg']:.2f} deg "
            "(target <= 1.5)"
        )
    lines += payload["notes"]
    emit(args, payload, "\n".join(lines))
