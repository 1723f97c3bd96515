"""Pictures and the report of a flatbed capture (used by ``facebooth flatbed``).

Signed maps (mean curvature, integrability) are coloured in HSV: hue red for positive
values and blue for negative ones, saturation from the magnitude (white at zero), full
value; pixels without a value are black.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from facebooth.outputs._images import false_colour, normals_to_rgb, scalar_to_gray, write_png

__all__ = ["process_flatbed", "robust_scale", "signed_to_rgb", "write_flatbed_outputs"]


def robust_scale(values: np.ndarray, *, percentile: float = 99.0) -> float:
    """The ``percentile`` of |values| over finite pixels (1.0 when there are none or all zero)."""
    v = np.abs(np.asarray(values, dtype=np.float64))
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 1.0
    s = float(np.percentile(v, percentile))
    return s if s > 0 else 1.0


def signed_to_rgb(values: np.ndarray, *, scale: float | None = None) -> np.ndarray:
    """Colour a signed map: positive red, negative blue, saturation from |value|.

    Parameters
    ----------
    values : ndarray of shape (H, W)
        Signed values; NaN where there is none.
    scale : float, optional
        The magnitude shown fully saturated (default: the 99th percentile of |values|).

    Returns
    -------
    rgb : ndarray of shape (H, W, 3)
        uint8 RGB; NaN pixels are black.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"values must have shape (H, W); got {v.shape}")
    if scale is None:
        scale = robust_scale(v)
    if not scale > 0:
        raise ValueError(f"scale must be positive; got {scale}")
    finite = np.isfinite(v)
    safe = np.where(finite, v, 0.0)
    hsv = np.empty(v.shape + (3,), dtype=np.float32)
    hsv[..., 0] = np.where(safe >= 0, 0.0, 240.0)  # degrees: red, blue
    hsv[..., 1] = np.clip(np.abs(safe) / scale, 0.0, 1.0)
    hsv[..., 2] = 1.0
    rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    out = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    out[~finite] = 0
    return out


def write_flatbed_outputs(out: Path, *, registered, fit, curvature, curl, height) -> dict:
    """Write the pictures and arrays of one flatbed capture into ``out``; return file names.

    ``registered`` is a :class:`capture.RegisteredScans`, ``fit`` a
    :class:`reconstruct.FlatbedNormals`; ``curvature``, ``curl`` and ``height`` are
    (h, w) maps (``height`` may be None).
    """
    from capture import write_scan

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, object] = {}
    t0 = time.perf_counter()
    names = []
    for k, angle in enumerate((0, 90, 180, 270)):
        name = f"registered_{angle:03d}.png"
        write_scan(out / name, registered.scans[k])
        names.append(name)
    files["registered"] = names
    write_png(out / "normals.png", normals_to_rgb(fit.normals))
    files["normals"] = "normals.png"
    write_png(out / "albedo.png", scalar_to_gray(fit.albedo, lo=0.0))
    files["albedo"] = "albedo.png"
    res_hi = robust_scale(fit.residual)
    write_png(out / "residual.png", false_colour(fit.residual, lo=0.0, hi=res_hi))
    files["residual"] = "residual.png"
    curv_scale = robust_scale(curvature)
    write_png(out / "curvature.png", signed_to_rgb(curvature, scale=curv_scale))
    files["curvature"] = "curvature.png"
    curl_scale = robust_scale(curl)
    write_png(out / "integrability.png", signed_to_rgb(curl, scale=curl_scale))
    files["integrability"] = "integrability.png"
    write_png(out / "mask.png", registered.mask.astype(np.uint8) * 255)
    files["mask"] = "mask.png"
    arrays = {
        "normals": fit.normals.astype(np.float32),
        "albedo": fit.albedo.astype(np.float32),
        "residual": fit.residual.astype(np.float32),
        "dropped": fit.dropped,
        "curvature": np.asarray(curvature, dtype=np.float32),
        "integrability": np.asarray(curl, dtype=np.float32),
        "mask": registered.mask,
        "rotations_deg": registered.rotations_deg,
        "transforms": registered.transforms,
        "roi": np.asarray(registered.roi),
    }
    if height is not None:
        write_png(out / "height.png", scalar_to_gray(height))
        files["height"] = "height.png"
        arrays["height"] = np.asarray(height, dtype=np.float32)
    np.savez(out / "flatbed.npz", **arrays)  # float noise does not compress; speed wins
    files["arrays"] = "flatbed.npz"
    return {
        "files": files,
        "scales": {
            "curvature_saturation_per_px": curv_scale,
            "integrability_saturation_per_px": curl_scale,
            "residual_top": res_hi,
        },
        "write_s": time.perf_counter() - t0,
    }


def process_flatbed(
    images,
    *,
    pattern_size=(9, 6),
    roi="auto",
    alpha_deg: float = 45.0,
    light_azimuth_deg: float = 90.0,
    shadows: str = "drop",
    height: bool = True,
) -> dict:
    """Register four scans, solve the normals, curvature, integrability and height.

    Returns a dict with ``registered``, ``fit``, ``curvature``, ``integrability``,
    ``height`` (None when ``height`` is false) and ``time_s`` per stage.
    """
    from capture import register_scans
    from reconstruct import flatbed_normals, integrability, integrate, mean_curvature

    times = {}
    t0 = time.perf_counter()
    registered = register_scans(list(images), pattern_size=pattern_size, roi=roi)
    times["register"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = flatbed_normals(
        registered.scans,
        registered.rotations_deg,
        alpha_deg=alpha_deg,
        light_azimuth_deg=light_azimuth_deg,
        mask=registered.mask,
        shadows=shadows,
    )
    times["normals"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    curvature = mean_curvature(fit.normals)
    times["curvature"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    curl = integrability(fit.normals)
    times["integrability"] = time.perf_counter() - t0
    z = None
    if height:
        t0 = time.perf_counter()
        z = integrate(fit.normals, np.all(np.isfinite(fit.normals), axis=-1))
        times["height"] = time.perf_counter() - t0
    return {
        "registered": registered,
        "fit": fit,
        "curvature": curvature,
        "integrability": curl,
        "height": z,
        "time_s": times,
    }
