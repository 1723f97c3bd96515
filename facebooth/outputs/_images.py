"""Images people look at: normal maps, scalar maps and false colour as 8-bit PNGs.

The encodings are the project's: a normal map puts x in [-1, 1] to R 0..255, y in
[-1, 1] to G 0..255 and z in [0, 1] to B 0..255; pixels without a value are black.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def write_png(path, image: np.ndarray) -> Path:
    """Write ``image`` (H, W) grey or (H, W, 3) RGB, uint8 or uint16, as a PNG.

    Colour images are given in RGB order (OpenCV writes BGR; the swap is done here).
    The parent folder is created; the write goes through a temporary file so that a
    failure leaves no partial PNG behind.
    """
    path = Path(path)
    image = np.asarray(image)
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"image must be uint8 or uint16; got {image.dtype}")
    if image.ndim == 3:
        if image.shape[2] != 3:
            raise ValueError(f"image must have shape (H, W) or (H, W, 3); got {image.shape}")
        image = image[:, :, ::-1]
    elif image.ndim != 2:
        raise ValueError(f"image must have shape (H, W) or (H, W, 3); got {image.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.png")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise OSError(f"could not encode PNG for {path}")
    tmp.write_bytes(buf.tobytes())
    tmp.replace(path)
    return path


def normals_to_rgb(normals: np.ndarray) -> np.ndarray:
    """Encode normals of shape (H, W, 3) as uint8 RGB; NaN pixels become black."""
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must have shape (H, W, 3); got {n.shape}")
    valid = np.all(np.isfinite(n), axis=2)
    rgb = np.zeros(n.shape, dtype=np.uint8)
    x = (np.clip(n[..., 0], -1, 1) + 1) * 127.5
    y = (np.clip(n[..., 1], -1, 1) + 1) * 127.5
    z = np.clip(n[..., 2], 0, 1) * 255.0
    enc = np.stack([x, y, z], axis=-1)
    rgb[valid] = np.round(enc[valid]).astype(np.uint8)
    return rgb


def scalar_to_gray(values: np.ndarray, *, lo=None, hi=None) -> np.ndarray:
    """Map a scalar image to uint8 grey between ``lo`` and ``hi`` (default: its finite range)."""
    v = np.asarray(values, dtype=np.float64)
    finite = np.isfinite(v)
    out = np.zeros(v.shape, dtype=np.uint8)
    if not finite.any():
        return out
    lo = float(np.min(v[finite])) if lo is None else float(lo)
    hi = float(np.max(v[finite])) if hi is None else float(hi)
    scale = 255.0 / (hi - lo) if hi > lo else 0.0
    out[finite] = np.round(np.clip((v[finite] - lo) * scale, 0, 255)).astype(np.uint8)
    return out


def false_colour(
    values: np.ndarray, *, lo=None, hi=None, colormap: int = cv2.COLORMAP_VIRIDIS
) -> np.ndarray:
    """Map a scalar image to uint8 RGB with an OpenCV colour map; NaN pixels become black."""
    grey = scalar_to_gray(values, lo=lo, hi=hi)
    rgb = cv2.applyColorMap(grey, colormap)[:, :, ::-1].copy()
    rgb[~np.isfinite(np.asarray(values, dtype=np.float64))] = 0
    return rgb
