"""The processing of one frame set, shared by the commands (``reconstruct`` now; later enrol).

``reconstruct_frameset`` subtracts the dark frame and runs EBPS; the lead extends it with
crop, weight mask and height. ``write_reconstruction`` puts the result on disk.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from facebooth._images import false_colour, normals_to_rgb, scalar_to_gray, write_png
from reconstruct import Calibration, EBPSResult, ebps_normals


@dataclass
class FrameSetReconstruction:
    """What :func:`reconstruct_frameset` returns.

    Attributes
    ----------
    ebps : EBPSResult
        Normals (H, W, 3) NaN where undefined, albedo, residual, valid and marked masks.
    timings_s : dict
        Seconds per stage (``dark``, ``ebps``, ``total``).
    quality : dict
        Figures about the result (valid/marked pixel counts, residual percentiles, ...).
    """

    ebps: EBPSResult
    timings_s: dict = field(default_factory=dict)
    quality: dict = field(default_factory=dict)


def subtract_dark(frameset) -> np.ndarray:
    """Lit frames minus the dark (ambient-only) frame, clipped at 0; float32 (n, H, W)."""
    frames = np.asarray(frameset.frames, dtype=np.float32)
    if frameset.dark is None:
        return frames.copy()
    return np.clip(frames - np.asarray(frameset.dark, dtype=np.float32)[None], 0, None)


def reconstruct_frameset(
    frameset,
    calibration: Calibration,
    *,
    mask=None,
    method: str = "grid",
    refine: str = "affine",
    implementation: str = "numba",
) -> FrameSetReconstruction:
    """Dark-frame subtraction, then EBPS normals, albedo and residual of a frame set.

    The calibration must have been made for the frame set's rig and lights.
    """
    calibration.check_compatible(
        rig=frameset.rig, n_lights=frameset.frames.shape[0], light_ids=frameset.light_ids
    )
    t0 = time.perf_counter()
    frames = subtract_dark(frameset)
    t1 = time.perf_counter()
    res = ebps_normals(
        frames,
        calibration,
        mask=mask,
        method=method,
        refine=refine,
        implementation=implementation,
    )
    t2 = time.perf_counter()
    r = res.residual[res.valid]
    quality = {
        "pixels": int(res.valid.size),
        "valid_pixels": int(res.valid.sum()),
        "marked_pixels": int(res.marked.sum()),
        "dark_threshold": res.dark_threshold,
        "residual_median": float(np.median(r)) if r.size else float("nan"),
        "residual_p95": float(np.percentile(r, 95)) if r.size else float("nan"),
        "albedo_median": float(np.median(res.albedo[res.valid])) if r.size else float("nan"),
        "method": res.method,
        "refine": res.refine,
        "implementation": res.implementation,
    }
    timings = {"dark": t1 - t0, "ebps": t2 - t1, "total": t2 - t0}
    return FrameSetReconstruction(ebps=res, timings_s=timings, quality=quality)


def write_reconstruction(result: FrameSetReconstruction, out_dir, *, extra=None) -> dict:
    """Write normals (npz + PNG), albedo PNG, residual PNG and ``report.json``.

    Returns the report (with the paths written).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    res = result.ebps
    np.savez_compressed(
        out / "normals.npz",
        normals=res.normals.astype(np.float32),
        albedo=res.albedo.astype(np.float32),
        residual=res.residual.astype(np.float32),
        valid=res.valid,
        marked=res.marked,
    )
    write_png(out / "normals.png", normals_to_rgb(res.normals))
    alb = res.albedo
    hi = float(np.nanpercentile(alb, 99.5)) if res.valid.any() else 1.0
    write_png(out / "albedo.png", scalar_to_gray(np.where(res.valid, alb, np.nan), lo=0, hi=hi))
    rhi = float(np.nanpercentile(res.residual, 99)) if res.valid.any() else 1.0
    write_png(out / "residual.png", false_colour(res.residual, lo=0, hi=max(rhi, 1e-6)))
    files = {
        k: str(out / f)
        for k, f in (
            ("normals_npz", "normals.npz"),
            ("normals_png", "normals.png"),
            ("albedo_png", "albedo.png"),
            ("residual_png", "residual.png"),
            ("report", "report.json"),
        )
    }
    report = {
        "timings_s": result.timings_s,
        "quality": result.quality,
        "files": files,
        **(extra or {}),
    }
    from facebooth._output import to_json

    (out / "report.json").write_text(to_json(report))
    json.loads((out / "report.json").read_text())  # written whole
    return report
