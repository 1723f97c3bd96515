"""The capture pipeline's files: what ``facebooth reconstruct`` (and the benchmarks) write.

There is one pipeline, :func:`facebooth.booth._walker.reconstruct_walker` (registration,
ambient subtraction, crop, EBPS, weight mask, integration, scale); this module runs it on
a frame set and puts its result on disk (:func:`write_reconstruction`), and places the
cropped result back on the camera's grid (:func:`uncrop`) for comparisons with ground
truth.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from facebooth._command import to_json
from facebooth.booth._walker import PipelineOptions, WalkerDetails, reconstruct_walker
from facebooth.outputs._images import false_colour, normals_to_rgb, scalar_to_gray, write_png
from facebooth.outputs._overview import mosaic
from reconstruct import Reconstruction


def run_pipeline(frameset, calibration, rig, options: PipelineOptions | None = None):
    """Reconstruct one frame set (see :func:`facebooth.booth._walker.reconstruct_walker`).

    Returns
    -------
    reconstruction : Reconstruction
        On the crop's grid.
    details : WalkerDetails
        As :func:`reconstruct_walker` returns it.

    Raises
    ------
    facebooth.booth._walker.CaptureRejected
        With the stage and the reason.
    """
    return reconstruct_walker(frameset, calibration, rig, options)


def uncrop(values, crop_box, image_size, *, fill=np.nan) -> np.ndarray:
    """Place an array of the crop's grid back into the full image.

    Parameters
    ----------
    values : ndarray of shape (h, w) or (h, w, k)
        On the crop's grid.
    crop_box : tuple of int
        ``(x, y, w, h)`` of the crop in the image (``details.crop.box``).
    image_size : tuple of int
        (H, W) of the image.
    fill : scalar
        Value outside the box (NaN: no value); boolean arrays are False there.

    Returns
    -------
    ndarray of shape (H, W) or (H, W, k)
    """
    values = np.asarray(values)
    x, y, w, h = (int(v) for v in crop_box)
    if values.shape[:2] != (h, w):
        raise ValueError(f"values must have the crop's shape ({h}, {w}); got {values.shape[:2]}")
    if values.dtype == bool:
        out = np.zeros(tuple(image_size) + values.shape[2:], dtype=bool)
    else:
        dtype = values.dtype if values.dtype.kind == "f" else np.float64
        out = np.full(tuple(image_size) + values.shape[2:], fill, dtype=dtype)
    out[y : y + h, x : x + w] = values
    return out


def _albedo_scale(recon: Reconstruction) -> float:
    alb = recon.albedo[recon.mask & np.isfinite(recon.albedo)]
    return float(np.percentile(alb, 99.5)) if alb.size else 1.0


def _tile(image: np.ndarray, label: str) -> np.ndarray:
    tile = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
    tile = np.ascontiguousarray(tile, dtype=np.uint8)
    scale = max(0.4, tile.shape[1] / 400.0)
    cv2.putText(
        tile, label, (6, int(22 * scale)), cv2.FONT_HERSHEY_SIMPLEX, 0.6 * scale, (255, 255, 0), 2
    )
    return tile


def overview_image(frames, recon: Reconstruction, light_ids=None) -> np.ndarray:
    """A labelled uint8 RGB mosaic of a reconstruction.

    The cropped ambient-free frames (scaled together, so that their relative brightness
    shows), then the normals, albedo, weight mask, height (false colour) and its shaded
    relief.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, h, w)
        The registered, ambient-free, cropped frames (``details.frames``).
    recon : Reconstruction
        On the same grid.
    """
    from facebooth.outputs._export import shaded_relief

    frames = np.nan_to_num(np.asarray(frames, dtype=np.float32))
    top = float(np.percentile(frames, 99.5)) or 1.0
    labels = list(light_ids) if light_ids is not None else [f"L{i + 1}" for i in range(len(frames))]
    tiles = [
        _tile(np.clip(f / top * 255.0, 0, 255).astype(np.uint8), str(lab))
        for f, lab in zip(frames, labels, strict=True)
    ]
    alb = np.where(recon.mask, recon.albedo, np.nan)
    tiles += [
        _tile(normals_to_rgb(recon.normals), "normals"),
        _tile(scalar_to_gray(alb, lo=0.0, hi=_albedo_scale(recon)), "albedo"),
        _tile(scalar_to_gray(recon.weight, lo=0.0, hi=1.0), "weight mask"),
        _tile(false_colour(recon.height), "height"),
        _tile(shaded_relief(recon.height, mm_per_pixel=recon.mm_per_pixel), "relief"),
    ]
    return mosaic(tiles, -(-len(tiles) // 2) if len(tiles) <= 10 else 5)


def write_reconstruction(
    recon: Reconstruction, details: WalkerDetails, out_dir, *, light_ids=None, extra=None
) -> dict:
    """Write a reconstruction's files and ``report.json``; return the report.

    Files in ``out_dir``: ``normals.npz`` (normals, albedo, residual, weight, mask,
    height in mm, pixel size, crop box), ``normals.png``, ``albedo.png``,
    ``residual.png``, ``weight_mask.png`` (the weight, black outside the mask),
    ``height.npz``, ``height_16bit.png``, ``height_false_colour.png``,
    ``height_relief.png``, ``mesh.ply`` and ``mesh.obj`` (masked pixels only, vertex
    normals and albedo colour), ``overview.png`` and ``report.json`` (time of each
    stage, crop, mask fraction, quality figures, registration, scale, files).
    """
    from facebooth.outputs._export import export_surface

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plain = details.to_dict()
    crop = plain["crop"]
    np.savez_compressed(
        out / "normals.npz",
        normals=recon.normals.astype(np.float32),
        albedo=recon.albedo.astype(np.float32),
        residual=recon.residual.astype(np.float32),
        weight=recon.weight.astype(np.float32),
        mask=recon.mask,
        height_mm=recon.height.astype(np.float32),
        mm_per_pixel=np.float64(recon.mm_per_pixel),
        crop_box=np.asarray(crop.get("box", []), dtype=np.int64),
    )
    files = {"normals_npz": out / "normals.npz"}
    files["normals_png"] = write_png(out / "normals.png", normals_to_rgb(recon.normals))
    alb = np.where(recon.mask, recon.albedo, np.nan)
    files["albedo_png"] = write_png(
        out / "albedo.png", scalar_to_gray(alb, lo=0.0, hi=_albedo_scale(recon))
    )
    res = np.where(recon.mask, recon.residual, np.nan)
    rhi = float(np.nanpercentile(res, 99)) if np.isfinite(res).any() else 1.0
    files["residual_png"] = write_png(
        out / "residual.png", false_colour(res, lo=0.0, hi=max(rhi, 1e-6))
    )
    files["weight_mask_png"] = write_png(
        out / "weight_mask.png", scalar_to_gray(recon.weight, lo=0.0, hi=1.0)
    )
    colour = np.clip(alb / _albedo_scale(recon), 0.0, 1.0)
    surface = export_surface(
        out,
        recon.height,
        mm_per_pixel=recon.mm_per_pixel,
        normals=recon.normals,
        albedo=colour,
    )
    names = {"npz": "height_npz", "png16": "height_16bit_png", "false_colour": "height_png"}
    names.update(relief="height_relief_png", ply="mesh_ply", obj="mesh_obj")
    files.update({names[k]: v for k, v in surface.items()})
    frames = details.frames
    if frames is not None:
        files["overview_png"] = write_png(
            out / "overview.png", overview_image(frames, recon, light_ids)
        )
    files["report"] = out / "report.json"
    height = recon.height[recon.mask & np.isfinite(recon.height)]
    report = {
        "timings_s": {k: float(v) for k, v in recon.timings.items()},
        "crop": {k: v for k, v in crop.items()},
        "mask_fraction": float(recon.quality.get("mask_fraction", recon.mask.mean())),
        "quality": dict(recon.quality),
        "registration": plain["registration"],
        "scale": plain["scale"],
        "height_mm": {
            "pixels": int(height.size),
            "range": float(np.ptp(height)) if height.size else float("nan"),
        },
        "size": list(recon.shape),
        "files": {k: str(v) for k, v in files.items()},
        **(extra or {}),
    }
    (out / "report.json").write_text(to_json(report) + "\n")
    return report
