"""Loader of a DiLiGenT object folder (Shi et al., CVPR 2016), e.g. ``diligent_ball/ballPNG``.

Files: ``filenames.txt`` (frame names), ``light_directions.txt`` (one unit direction per
frame), ``light_intensities.txt`` (one RGB intensity per frame), 16-bit RGB PNG frames,
``mask.png`` and ``Normal_gt.mat`` (key ``Normal_gt``, H x W x 3).

Conventions, checked against the images in the tests: light directions and normals are
in camera axes, x to the image's right, y up, z toward the camera (each frame's brightest
ball pixel has its ground-truth normal close to that frame's light).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from capture._seitz import PhotometricSet


def _read_table(path, columns):
    arr = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if arr.shape[1] != columns:
        raise ValueError(f"{path}: expected {columns} columns; got shape {arr.shape}")
    return arr


def load_diligent(folder, *, frames: str = "grey") -> PhotometricSet:
    """Load a DiLiGenT object folder.

    Parameters
    ----------
    folder : path
        The object folder (``.../ballPNG``).
    frames : {"grey"}
        Frames are converted to grey: each colour channel divided by that frame's light
        intensity for the channel, then averaged.

    Returns
    -------
    PhotometricSet
        ``frames`` float32 (n, H, W) in units of the 16-bit range, ``light_intensities``
        the mean of the RGB intensities, ``normals`` from ``Normal_gt.mat`` (NaN outside
        the mask).
    """
    from scipy.io import loadmat

    if frames != "grey":
        raise ValueError(f"frames must be one of 'grey'; got {frames!r}")
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"no DiLiGenT folder {folder}")
    names = [n.strip() for n in (folder / "filenames.txt").read_text().split() if n.strip()]
    dirs = _read_table(folder / "light_directions.txt", 3)
    inten = _read_table(folder / "light_intensities.txt", 3)
    if not len(names) == dirs.shape[0] == inten.shape[0]:
        raise ValueError(
            f"{folder}: {len(names)} file names, {dirs.shape[0]} light directions and "
            f"{inten.shape[0]} intensities do not match"
        )
    stack = []
    for name in names:
        img = cv2.imread(str(folder / name), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise OSError(f"cannot read {folder / name}")
        stack.append(img)
    shape = stack[0].shape
    out = np.empty((len(names),) + shape[:2], dtype=np.float32)
    for i, img in enumerate(stack):
        if img.shape != shape:
            raise ValueError(f"{names[i]} has shape {img.shape}; the first frame has {shape}")
        rgb = img[:, :, ::-1].astype(np.float64) / 65535.0 if img.ndim == 3 else img[..., None]
        out[i] = (rgb / inten[i][None, None, : rgb.shape[2]]).mean(axis=2)
    mask_img = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_UNCHANGED)
    if mask_img is None:
        raise OSError(f"cannot read {folder / 'mask.png'}")
    mask = (mask_img.max(axis=2) if mask_img.ndim == 3 else mask_img) > 127
    normals = None
    gt = folder / "Normal_gt.mat"
    if gt.exists():
        n = loadmat(str(gt))["Normal_gt"].astype(np.float64)
        norm = np.linalg.norm(n, axis=2)
        good = mask & (norm > 0.5)
        normals = np.full(n.shape, np.nan)
        normals[good] = n[good] / norm[good, None]
    return PhotometricSet(
        name=folder.name,
        frames=out,
        light_directions=dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
        light_intensities=inten.mean(axis=1),
        mask=mask,
        normals=normals,
        files=tuple(str(folder / n) for n in names),
    )
