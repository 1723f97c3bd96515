"""Loader of Seitz's photometric-stereo images ("psmImages": 12 lights, TGA frames, masks).

Folder layout (``seitz_psm``): ``lights.txt`` (a count, then one unit direction per line),
and one folder per object (``gray``, ``chrome``, ``cat``, ``horse``, ``buddha``, ...) with
``<name>.<k>.tga`` for k = 0..11 and ``<name>.mask.tga``. OpenCV does not read TGA, so the
(uncompressed or run-length encoded) TGA files are decoded here.

Conventions, checked against the images in the tests: the light directions are in camera
axes, x to the image's right, y up, z toward the camera (on the gray sphere each frame's
brightest point has its normal close to its light).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class PhotometricSet:
    """Frames of one object under known distant lights.

    Attributes
    ----------
    name : str
    frames : ndarray of shape (n_lights, H, W)
        float32 linear grey intensities (divided by the light intensities when known).
    light_directions : ndarray of shape (n_lights, 3)
        Unit vectors toward the lights: x right, y up, z toward the camera.
    light_intensities : ndarray of shape (n_lights,)
        Relative intensities the frames were divided by (ones when unknown).
    mask : ndarray of shape (H, W) of bool
        The object's pixels.
    normals : ndarray of shape (H, W, 3) or None
        Ground-truth unit normals, NaN outside the object, when the data set has them.
    files : tuple of str
        The frame files, in order.
    """

    name: str
    frames: np.ndarray
    light_directions: np.ndarray
    light_intensities: np.ndarray
    mask: np.ndarray
    normals: np.ndarray | None
    files: tuple


def read_tga(path) -> np.ndarray:
    """Decode a TGA image (types 2, 3, 10, 11; 8/24/32 bits) to (H, W) or (H, W, 3) RGB uint8."""
    path = Path(path)
    data = path.read_bytes()
    if len(data) < 18:
        raise ValueError(f"{path}: not a TGA file (only {len(data)} bytes)")
    id_len, cmap_type, img_type = data[0], data[1], data[2]
    width = int.from_bytes(data[12:14], "little")
    height = int.from_bytes(data[14:16], "little")
    bpp, desc = data[16], data[17]
    if cmap_type != 0 or img_type not in (2, 3, 10, 11):
        raise ValueError(f"{path}: unsupported TGA type {img_type} (colour map {cmap_type})")
    if bpp not in (8, 24, 32):
        raise ValueError(f"{path}: unsupported TGA depth of {bpp} bits")
    nch = bpp // 8
    offset = 18 + id_len
    count = width * height
    if img_type in (2, 3):
        raw = np.frombuffer(data, dtype=np.uint8, count=count * nch, offset=offset)
    else:
        raw = _decode_rle(data, offset, count, nch, path)
    img = raw.reshape(height, width, nch)
    if not desc & 0x20:  # origin at the bottom-left: rows stored bottom-up
        img = img[::-1]
    if desc & 0x10:
        img = img[:, ::-1]
    if nch == 1:
        return np.ascontiguousarray(img[:, :, 0])
    return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB


def _decode_rle(data, offset, count, nch, path):
    out = np.empty(count * nch, dtype=np.uint8)
    pos, i = offset, 0
    buf = memoryview(data)
    while i < count * nch:
        if pos >= len(data):
            raise ValueError(f"{path}: truncated run-length data")
        head = data[pos]
        pos += 1
        n = (head & 0x7F) + 1
        if head & 0x80:
            px = np.frombuffer(buf[pos : pos + nch], dtype=np.uint8)
            out[i : i + n * nch] = np.tile(px, n)
            pos += nch
        else:
            out[i : i + n * nch] = np.frombuffer(buf[pos : pos + n * nch], dtype=np.uint8)
            pos += n * nch
        i += n * nch
    return out


def read_seitz_lights(path) -> np.ndarray:
    """Read ``lights.txt``: a count, then that many directions; returns (n, 3) unit vectors."""
    path = Path(path)
    values = path.read_text().split()
    if not values:
        raise ValueError(f"{path}: empty light file")
    n = int(values[0])
    nums = np.array([float(v) for v in values[1:]], dtype=np.float64)
    if nums.size != 3 * n:
        raise ValueError(
            f"{path}: expected {n} directions (3 numbers each); got {nums.size} numbers"
        )
    dirs = nums.reshape(n, 3)
    return dirs / np.linalg.norm(dirs, axis=1, keepdims=True)


def load_seitz(root, name: str) -> PhotometricSet:
    """Load object ``name`` (e.g. ``"gray"``, ``"cat"``) of a ``seitz_psm`` folder.

    The frames are 8-bit RGB; they are converted to grey as the mean of the channels,
    in the 0..1 range. Seitz's images carry no ground-truth normals (``normals`` is None).
    """
    root = Path(root)
    folder = root / name
    if not folder.is_dir():
        raise FileNotFoundError(f"no object folder {folder}")
    lights = read_seitz_lights(root / "lights.txt")
    files = [folder / f"{name}.{k}.tga" for k in range(lights.shape[0])]
    missing = [str(f) for f in files if not f.exists()]
    if missing:
        raise FileNotFoundError(f"{name}: missing frames {missing}")
    frames = []
    for f in files:
        img = read_tga(f).astype(np.float32) / 255.0
        frames.append(img.mean(axis=2) if img.ndim == 3 else img)
    frames = np.stack(frames)
    mask_file = folder / f"{name}.mask.tga"
    if mask_file.exists():
        m = read_tga(mask_file)
        mask = (m.max(axis=2) if m.ndim == 3 else m) > 127
    else:
        mask = np.ones(frames.shape[1:], dtype=bool)
    return PhotometricSet(
        name=name,
        frames=frames,
        light_directions=lights,
        light_intensities=np.ones(lights.shape[0]),
        mask=mask,
        normals=None,
        files=tuple(str(f) for f in files),
    )
