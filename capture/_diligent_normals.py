"""Ground-truth DiLiGenT normal maps with depth, in the layout of the BiNI data release.

One folder per object holding ``normal_map.png`` (16-bit RGB), ``mask.png`` (8-bit),
``K.txt`` (3x3 camera matrix, ``np.savetxt``) and ``depth_gt.npz`` (key ``depth_gt``,
depth in mm along the optical axis, NaN outside the object).

The normal map's channels, read as R, G, B and mapped from 0..65535 to [-1, 1], are the
normal in our camera axes (x right, y up, z toward the camera): checked against the
gradients of ``log(depth_gt)`` under perspective, where this reading agrees to a few
parts per million and any sign flip is off by the size of the gradient itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = ["DiligentNormals", "diligent_normal_objects", "load_diligent_normals"]

_FILES = ("normal_map.png", "mask.png", "K.txt", "depth_gt.npz")


@dataclass(frozen=True)
class DiligentNormals:
    """One object: ground-truth normals, mask, camera and depth.

    Attributes
    ----------
    name : str
        The object's folder name (``bear``, ``cat``, ...).
    normals : ndarray of shape (H, W, 3), float32
        Unit normals (x right, y up, z toward the camera), NaN outside ``mask``.
    mask : ndarray of shape (H, W), bool
        The object's pixels.
    intrinsics : ndarray of shape (3, 3)
        Camera matrix ``K`` (column u right, row v down).
    depth_mm : ndarray of shape (H, W), float32
        Ground-truth depth along the optical axis in mm, NaN where unknown.
    """

    name: str
    normals: np.ndarray
    mask: np.ndarray
    intrinsics: np.ndarray
    depth_mm: np.ndarray

    def __post_init__(self):
        h, w = self.mask.shape
        if self.normals.shape != (h, w, 3):
            raise ValueError(f"normals must have shape {(h, w, 3)}; got {self.normals.shape}")
        if self.depth_mm.shape != (h, w):
            raise ValueError(f"depth_mm must have shape {(h, w)}; got {self.depth_mm.shape}")
        if self.intrinsics.shape != (3, 3):
            raise ValueError(f"intrinsics must have shape (3, 3); got {self.intrinsics.shape}")


def diligent_normal_objects(root) -> list[str]:
    """Names of the subfolders of ``root`` that hold the four files of an object, sorted."""
    root = Path(root)
    if not root.is_dir():
        raise OSError(f"no such folder: {root}")
    return sorted(
        p.name for p in root.iterdir() if p.is_dir() and all((p / f).is_file() for f in _FILES)
    )


def load_diligent_normals(folder) -> DiligentNormals:
    """Load one object folder (see the module docstring for the layout).

    Pixels of the mask whose encoded normal is zero (no value) are removed from the
    mask; the depth is NaN outside the ground truth.
    """
    folder = Path(folder)
    missing = [f for f in _FILES if not (folder / f).is_file()]
    if missing:
        raise OSError(f"{folder} is not a DiLiGenT normal-map folder: missing {', '.join(missing)}")
    raw = cv2.imread(str(folder / "normal_map.png"), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 3 or raw.shape[2] != 3:
        raise OSError(f"{folder / 'normal_map.png'} is not a 3-channel image")
    if raw.dtype != np.uint16:
        raise OSError(f"{folder / 'normal_map.png'} must be 16-bit; got {raw.dtype}")
    rgb = raw[:, :, ::-1].astype(np.float64) / 65535.0 * 2.0 - 1.0
    m = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise OSError(f"could not read {folder / 'mask.png'}")
    if m.shape != raw.shape[:2]:
        raise OSError(f"mask.png has shape {m.shape}; normal_map.png has {raw.shape[:2]}")
    norm = np.linalg.norm(rgb, axis=2)
    mask = (m > 127) & (norm > 0.5)
    normals = np.full(rgb.shape, np.nan, dtype=np.float32)
    normals[mask] = (rgb[mask] / norm[mask][:, None]).astype(np.float32)
    k = np.loadtxt(folder / "K.txt")
    with np.load(folder / "depth_gt.npz") as z:
        if "depth_gt" not in z:
            raise OSError(f"{folder / 'depth_gt.npz'} has no key 'depth_gt'")
        depth = np.asarray(z["depth_gt"], dtype=np.float32)
    return DiligentNormals(
        name=folder.name,
        normals=normals,
        mask=mask,
        intrinsics=np.asarray(k, dtype=np.float64),
        depth_mm=depth,
    )
