"""``facebooth eval reconstruct``: reconstruction accuracy on synthetic and real ground truth.

The command later issues and benchmarks use to report accuracy. Three parts, each with a
per-object table (and with ``--out`` error-map PNGs, ``results.json`` and
``results.md``):

- ``synthetic``: ``--synthetic N`` walkers of the seeded synthetic booth (moving, at
  640x480) go through the whole capture pipeline (:func:`facebooth.booth._walker.reconstruct_walker`,
  EBPS calibrated on the booth's synthetic reference sphere). Normals are compared with
  the true normals over the true skin mask intersected with the reconstructed mask;
  heights (mm, the pipeline's own scale from the face's width) over the same pixels
  after removing the offset (the mean difference). The weight mask's share of the true
  face and the share of non-face pixels in it are given too.
- ``diligent_ball``: DiLiGenT's ball, calibrated on one colour of an 8x8-pixel
  checkerboard of its pixels and measured on the other against ``Normal_gt.mat`` (a
  left/right split would ask the shading model to extrapolate), beside Woodham least
  squares on the same pixels.
- ``diligent_normals``: the ground-truth normal maps of DiLiGenT's objects integrated
  under perspective (``K.txt``) by the discontinuity-aware weighted Poisson solver and
  compared with ``depth_gt.npz`` after removing the scale (median ratio), as bilateral
  normal integration (Cao et al. 2022) evaluates them: the mean absolute depth error
  (MADE) and the RMSE.

Angular errors: mean, median, and the shares of pixels under 5, 10 and 20 degrees.
Real data sets not found under ``--data`` are skipped with a note.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facebooth._command import add_count, emit, progress, to_json
from facebooth._errors import UsageError
from facebooth.bench._args import add_data, add_out, add_parser, add_seed, add_table_size
from facebooth.evaluate._data import diligent_objects

ANGLE_RANGE_DEG = 20.0  # colour range of the angular-error maps
HEIGHT_RANGE_MM = 10.0  # symmetric colour range of the synthetic height-error maps
DEPTH_RANGE_MM = 1.0  # colour range of the DiLiGenT depth-error maps


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "reconstruct",
        run,
        "normal and height accuracy: synthetic walkers, DiLiGenT ball and normal maps",
        __doc__,
    )
    add_data(p)
    add_count(p, "--synthetic", 3, "synthetic walkers (default 3; 0 skips them)", least=0)
    add_seed(p, "synthetic booth seed (default 0)")
    add_table_size(p, "EBPS signature table size")
    add_count(p, "--block", 8, "checkerboard block of the ball split")
    p.add_argument(
        "--objects", nargs="+", default=None, help="DiLiGenT normal-map objects (default: all)"
    )
    p.add_argument("--no-real", action="store_true", help="skip the DiLiGenT data sets")
    add_out(p, "folder for error maps and tables")


def _angle_png(out, name, normals, truth, region):
    from facebooth.outputs._images import false_colour, write_png
    from reconstruct import angular_error

    err = np.where(region, angular_error(normals, truth), np.nan)
    write_png(out / f"{name}_angular_error.png", false_colour(err, lo=0.0, hi=ANGLE_RANGE_DEG))


def eval_synthetic(n, seed, *, table_size=10000, out=None) -> dict:
    """The whole pipeline on ``n`` synthetic walkers against their ground truth."""
    from capture import SyntheticBooth, default_rig
    from facebooth.booth._calibrate import calibrate_rig
    from facebooth.booth._pipeline import uncrop
    from facebooth.booth._walker import CaptureRejected, reconstruct_walker
    from facebooth.outputs._images import false_colour, write_png
    from reconstruct import angular_error_stats, height_error_map, height_error_stats

    rig = default_rig()
    booth = SyntheticBooth(seed=seed, rig=rig)
    sphere, _ = booth.render_sphere()
    cal, _, _ = calibrate_rig(sphere, rig, table_size=table_size)
    objects, rejected = {}, []
    for subject in progress(range(n), desc="walkers"):
        fs, truth = booth.render_walker(subject, 0)
        try:
            recon, details = reconstruct_walker(fs, cal, rig)
        except CaptureRejected as exc:
            rejected.append({"subject": subject, "stage": exc.stage, "reason": exc.reason})
            continue
        shape = truth.height_mm.shape
        box = details.crop.box
        normals = uncrop(recon.normals, box, shape)
        height = uncrop(recon.height.astype(np.float64), box, shape)
        mask = uncrop(recon.mask, box, shape)
        region = truth.face_mask & mask
        # the skin the crop saw and EBPS gave a normal to, whatever the weight mask kept
        skin = truth.face_mask & np.all(np.isfinite(normals), axis=2)
        name = f"walker{subject}"
        objects[name] = {
            "angular_error": angular_error_stats(normals, truth.normals, region),
            "angular_error_all_skin": angular_error_stats(normals, truth.normals, skin),
            "height_error_mm": height_error_stats(height, truth.height_mm, region),
            "mask": {
                "face_kept": float(region.sum() / max(truth.face_mask.sum(), 1)),
                "non_face_fraction": float((mask & ~truth.face_mask).sum() / max(mask.sum(), 1)),
            },
            "crop_method": details.crop.method,
            "mm_per_pixel": {"estimated": recon.mm_per_pixel, "true": float(truth.mm_per_pixel)},
        }
        if out is not None:
            _angle_png(out, name, normals, truth.normals, region)
            err = height_error_map(height, truth.height_mm, region)
            write_png(
                out / f"{name}_height_error.png",
                false_colour(err, lo=-HEIGHT_RANGE_MM, hi=HEIGHT_RANGE_MM),
            )
    return {
        "walkers": n,
        "seed": seed,
        "table_size": table_size,
        "objects": objects,
        "summary": _mean_summary(objects),
        "rejected": rejected,
        "region": "true skin mask ∩ reconstructed (weight) mask; height after removing the offset",
    }


def _mean_summary(objects: dict) -> dict:
    """Means over objects of the main figures."""
    if not objects:
        return {}
    rows = list(objects.values())
    ang = [r["angular_error"] for r in rows]
    out = {
        "mean_deg": float(np.mean([a["mean_deg"] for a in ang])),
        "median_deg": float(np.mean([a["median_deg"] for a in ang])),
        "under_deg": {
            k: float(np.mean([a["under_deg"][k] for a in ang])) for k in ang[0]["under_deg"]
        },
    }
    if "height_error_mm" in rows[0]:
        out["height_rmse_mm"] = float(np.mean([r["height_error_mm"]["rmse"] for r in rows]))
        out["height_mean_abs_mm"] = float(np.mean([r["height_error_mm"]["mean_abs"] for r in rows]))
    return out


def eval_ball(folder, *, block=8, out=None) -> dict:
    """EBPS on the DiLiGenT ball, calibrated on one checkerboard colour, tested on the other."""
    from capture import load_diligent
    from facebooth.evaluate._normals import half_sphere_test
    from reconstruct import angular_error_stats, woodham_normals

    d = load_diligent(folder)
    _, test, res = half_sphere_test(d.frames, d.mask, d.normals, block=block)
    woodham, _ = woodham_normals(d.frames, d.light_directions)
    if out is not None:
        _angle_png(out, "diligent_ball_ebps", res.normals, d.normals, test)
        _angle_png(out, "diligent_ball_woodham", woodham, d.normals, test)
    return {
        "ebps": angular_error_stats(res.normals, d.normals, test),
        "woodham": angular_error_stats(woodham, d.normals, test),
        "split": f"checkerboard of {block}x{block}-pixel blocks: calibrated on one colour, "
        "measured on the other",
    }


def eval_normal_maps(root, *, names=None, out=None) -> dict:
    """Perspective integration of DiLiGenT's ground-truth normal maps against their depth."""
    from capture import load_diligent_normals
    from facebooth.outputs._images import false_colour, write_png
    from reconstruct import height_error_map, height_error_stats, integrate

    available = diligent_objects(root, names)
    objects = {}
    for name in progress(available, desc="objects"):
        obj = load_diligent_normals(Path(root) / name)
        depth = integrate(
            obj.normals,
            obj.mask,
            intrinsics=obj.intrinsics,
            discontinuities="adaptive",
            tol=1e-4,
        )
        stats = height_error_stats(depth, obj.depth_mm, remove="scale")
        objects[name] = {"depth_error_mm": stats, "made_mm": stats["mean_abs"]}
        if out is not None:
            err = np.abs(height_error_map(depth, obj.depth_mm, remove="scale"))
            write_png(out / f"{name}_depth_error.png", false_colour(err, lo=0.0, hi=DEPTH_RANGE_MM))
    return {
        "objects": objects,
        "integration": "weighted Poisson, perspective (K.txt), discontinuities='adaptive', tol 1e-4",
        "error_metric": "|s * depth - depth_gt| (mm), s = the median ratio depth_gt / depth",
    }


def _angle_cells(a) -> str:
    """Mean, median and the shares under 5, 10 and 20 degrees of an angular-error summary."""
    u = a["under_deg"]
    return (
        f"{a['mean_deg']:.2f} | {a['median_deg']:.2f} | {u['5']:.2f} | "
        f"{u['10']:.2f} | {u['20']:.2f}"
    )


def _tables(payload) -> list[str]:
    lines = []
    syn = payload.get("synthetic")
    if syn and syn["objects"]:
        lines.append(
            "| walker | mean deg | median deg | <5 | <10 | <20 | height RMSE mm | face kept | "
            "non-face |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for name, row in syn["objects"].items():
            lines.append(
                f"| {name} | {_angle_cells(row['angular_error'])} | "
                f"{row['height_error_mm']['rmse']:.2f} | "
                f"{row['mask']['face_kept']:.2f} | {row['mask']['non_face_fraction']:.3f} |"
            )
        lines.append("")
    ball = payload.get("diligent_ball")
    if ball:
        lines.append("| DiLiGenT ball | mean deg | median deg | <5 | <10 | <20 |")
        lines.append("|---|---|---|---|---|---|")
        for name in ("ebps", "woodham"):
            lines.append(f"| {name} | {_angle_cells(ball[name])} |")
        lines.append("")
    maps = payload.get("diligent_normals")
    if maps:
        lines.append("| DiLiGenT object | MADE mm | RMSE mm | median mm |")
        lines.append("|---|---|---|---|")
        for name, row in maps["objects"].items():
            e = row["depth_error_mm"]
            lines.append(
                f"| {name} | {e['mean_abs']:.3f} | {e['rmse']:.3f} | {e['median_abs']:.3f} |"
            )
        lines.append("")
    return lines


def run(args):
    from facebooth.bench._environment import describe_environment
    from facebooth.evaluate._data import datasets_root

    root = args.data if args.data is not None else datasets_root()
    if args.data is not None and not args.data.is_dir():
        raise UsageError(f"--data {args.data} is not a folder")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    if args.objects and root is not None and not args.no_real:
        diligent_objects(Path(root) / "diligent_normals", args.objects)  # refuse before the work
    payload: dict = {"notes": []}
    if args.synthetic:
        payload["synthetic"] = eval_synthetic(
            args.synthetic, args.seed, table_size=args.table_size, out=args.out
        )
    if args.no_real:
        payload["notes"].append("DiLiGenT skipped (--no-real)")
    elif root is None:
        payload["notes"].append("DiLiGenT skipped: no data folder (give --data or FACEBOOTH_DATA)")
    else:
        payload["data"] = str(root)
        ball = Path(root) / "diligent_ball" / "ballPNG"
        if ball.is_dir():
            payload["diligent_ball"] = eval_ball(ball, block=args.block, out=args.out)
        else:
            payload["notes"].append(f"diligent_ball skipped: {ball} not found")
        maps = Path(root) / "diligent_normals"
        if maps.is_dir():
            payload["diligent_normals"] = eval_normal_maps(maps, names=args.objects, out=args.out)
        else:
            payload["notes"].append(f"diligent_normals skipped: {maps} not found")
    if not any(k in payload for k in ("synthetic", "diligent_ball", "diligent_normals")):
        raise UsageError("nothing to evaluate: " + "; ".join(payload["notes"] or ["--synthetic 0"]))
    payload["environment"] = describe_environment()
    lines = _tables(payload) + payload["notes"]
    if args.out is not None:
        (args.out / "results.json").write_text(to_json(payload) + "\n")
        (args.out / "results.md").write_text("\n".join(lines) + "\n")
    emit(args, payload, "\n".join(lines))
