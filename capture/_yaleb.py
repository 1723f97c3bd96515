"""The Extended Yale Face Database B, cropped frontal pose (``CroppedYale`` layout).

Layout: one folder per subject ``yaleBxx/`` holding 64 images ``yaleBxx_P00A+aaaE+ee.pgm``
(one point light, azimuth ``A`` and elevation ``E`` in degrees), some flagged by the original
distribution as ``yaleBxx_P00A+aaaE+ee.pgm.bad`` (kept, and marked), and the ambient image
``yaleBxx_P00_Ambient.pgm`` (cropped like the lit images for B01-B10, a 640x480 full frame
for B11 and later, which is then not on the grid of the lit images).

Axes: x to the image's right, y up, z toward the camera. A positive azimuth lights the
subject from the image's left, a positive elevation from above, so the light direction is
``(-sin A cos E, sin E, cos A cos E)`` (checked against the images in the tests).

Subsets (Georghiades, Belhumeur and Kriegman 2001; Lee, Ho and Kriegman 2005) by the angle
theta between the light and the camera axis, ``cos theta = cos A cos E`` rounded to whole
degrees: 1 for theta <= 12, 2 for 13-25, 3 for 26-51, 4 for 52-77, 5 for >= 78; 7, 12,
12, 14 and 19 images per subject.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

_NAME = re.compile(r"^(yaleB\d+)_P00A([+-]\d{3})E([+-]\d{2})\.pgm(\.bad)?$")
_SUBSET_UPPER = (12, 25, 51, 77)  # inclusive upper bounds of subsets 1..4, in whole degrees
YALEB_SUBSET_COUNTS = {1: 7, 2: 12, 3: 12, 4: 14, 5: 19}


def yaleb_light_direction(azimuth, elevation) -> np.ndarray:
    """Unit light directions of shape (..., 3) from azimuth and elevation in degrees.

    Parameters
    ----------
    azimuth, elevation : array_like of shape (...)
        Degrees, as in the Yale B file names.

    Returns
    -------
    ndarray of shape (..., 3)
        ``(-sin A cos E, sin E, cos A cos E)``: x to the image's right, y up, z toward the
        camera (a positive azimuth lights the image's left half).
    """
    a = np.deg2rad(np.asarray(azimuth, dtype=float))
    e = np.deg2rad(np.asarray(elevation, dtype=float))
    return np.stack([-np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)], axis=-1)


def yaleb_subset(azimuth, elevation) -> np.ndarray:
    """The Yale B subset (1-5) of lights given by azimuth and elevation in degrees.

    The angle to the camera axis is ``arccos(cos A cos E)`` rounded to whole degrees, so
    the A+-035E+40 images (51.1 degrees) fall in subset 3 as in the published split.

    Returns
    -------
    ndarray of int, shape like the broadcast inputs
    """
    a = np.deg2rad(np.asarray(azimuth, dtype=float))
    e = np.deg2rad(np.asarray(elevation, dtype=float))
    theta = np.rint(np.rad2deg(np.arccos(np.clip(np.cos(a) * np.cos(e), -1.0, 1.0))))
    return (1 + np.searchsorted(np.array(_SUBSET_UPPER), theta, side="left")).astype(int)


def parse_yaleb_name(name: str):
    """Parse ``yaleBxx_P00A+aaaE+ee.pgm[.bad]``; return (subject, A, E, bad) or None."""
    m = _NAME.match(name)
    if m is None:
        return None
    return m.group(1), int(m.group(2)), int(m.group(3)), m.group(4) is not None


@dataclass(frozen=True)
class YaleBSet:
    """Images of the cropped Yale B, one row per lit image.

    Attributes
    ----------
    images : ndarray of shape (N, H, W), float32
        Grey levels 0..255 (resized when the loader was asked to).
    subjects : tuple of str
        Subject folder names; ``labels`` index into it.
    labels : ndarray of shape (N,), int
    azimuth, elevation : ndarray of shape (N,), float
        Degrees.
    light_directions : ndarray of shape (N, 3)
        Unit vectors, x right, y up, z toward the camera.
    subset : ndarray of shape (N,), int
        1..5.
    bad : ndarray of shape (N,), bool
        Flagged ``.pgm.bad`` by the original distribution (kept in the set).
    names : tuple of str
        File names.
    ambient : dict of str to ndarray of shape (H, W)
        The ambient image of each subject whose ``_Ambient.pgm`` is on the grid of the lit
        images (the cropped ones); subjects whose ambient image is a full frame are absent.
    """

    images: np.ndarray
    subjects: tuple
    labels: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray
    light_directions: np.ndarray
    subset: np.ndarray
    bad: np.ndarray
    names: tuple
    ambient: dict = field(default_factory=dict)

    @classmethod
    def from_angles(
        cls, images, subjects, labels, azimuth, elevation, *, bad, names, ambient=None
    ) -> YaleBSet:
        """A set whose light directions and subsets follow from the lights' angles.

        Parameters
        ----------
        images : array_like of shape (N, H, W)
            Grey levels (stored as float32).
        subjects : tuple of str
        labels, azimuth, elevation, bad : array_like of shape (N,)
            Subject indices, light angles in degrees and the ``.pgm.bad`` flags.
        names : sequence of str
        ambient : dict, optional
            Ambient image per subject (default none).
        """
        az = np.asarray(azimuth, dtype=float)
        el = np.asarray(elevation, dtype=float)
        return cls(
            images=np.asarray(images).astype(np.float32),
            subjects=tuple(subjects),
            labels=np.asarray(labels, dtype=int),
            azimuth=az,
            elevation=el,
            light_directions=yaleb_light_direction(az, el),
            subset=yaleb_subset(az, el),
            bad=np.asarray(bad, dtype=bool),
            names=tuple(names),
            ambient={} if ambient is None else ambient,
        )

    def select(self, keep) -> YaleBSet:
        """The rows where boolean ``keep`` of shape (N,) is true (same subjects)."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != self.labels.shape:
            raise ValueError(f"keep must have shape {self.labels.shape}; got {keep.shape}")
        idx = np.flatnonzero(keep)
        return YaleBSet(
            images=self.images[idx],
            subjects=self.subjects,
            labels=self.labels[idx],
            azimuth=self.azimuth[idx],
            elevation=self.elevation[idx],
            light_directions=self.light_directions[idx],
            subset=self.subset[idx],
            bad=self.bad[idx],
            names=tuple(self.names[i] for i in idx),
            ambient=self.ambient,
        )

    def resized(self, size, *, shift=(0, 0)) -> YaleBSet:
        """The images translated by whole pixels, then resized by area averaging.

        Parameters
        ----------
        size : (H, W)
            The new grid.
        shift : (int, int)
            Translation ``(down, right)`` in pixels of the current images, applied before
            resizing, with the border extended by its edge values. A whole-pixel shift at
            the source resolution is a sub-pixel shift on a coarser grid without the blur of
            interpolation (used to search small misregistrations of pre-aligned probes).

        Returns
        -------
        YaleBSet
            The same rows; the ambient images resized (not translated).
        """
        size = _check_size(size)
        dy, dx = shift
        if int(dy) != dy or int(dx) != dx:
            raise ValueError(f"shift must be whole pixels (down, right); got {shift}")
        imgs = self.images
        if dy or dx:  # order 0: whole pixels are copied exactly, the border repeated
            imgs = ndimage.shift(imgs, (0, int(dy), int(dx)), order=0, mode="nearest")
        return replace(
            self,
            images=np.stack([_resize(im, size) for im in imgs]).astype(np.float32),
            ambient={k: _resize(a, size) for k, a in self.ambient.items()},
        )


def _check_size(size) -> tuple:
    size = tuple(int(s) for s in size)
    if len(size) != 2 or min(size) < 1:
        raise ValueError(f"size must be (H, W) with positive entries; got {size}")
    return size


def _read_pgm(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise OSError(f"could not read image {path}")
    if img.ndim != 2:
        raise OSError(f"{path} is not a grey image (shape {img.shape})")
    return img


def _resize(img: np.ndarray, size) -> np.ndarray:
    img = img.astype(np.float32)
    if size is None or tuple(img.shape) == tuple(size):
        return img
    h, w = size
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


def load_yaleb(root, *, subjects=None, size=None, include_bad=True) -> YaleBSet:
    """Load the cropped Extended Yale B from ``root`` (the folder of ``yaleBxx/`` folders).

    Parameters
    ----------
    root : path
        Folder holding the subject folders (any subset of the 38 subjects).
    subjects : sequence of str or int, optional
        Subject names (``"yaleB01"``) or numbers (``1``); default all folders found.
    size : (H, W), optional
        Resize every image to this size by area averaging (e.g. ``(48, 42)``).
    include_bad : bool
        Keep the frames flagged ``.pgm.bad`` (the literature keeps them in the test sets).

    Returns
    -------
    YaleBSet
    """
    root = Path(root)
    if not root.is_dir():
        raise OSError(f"Yale B folder {root} does not exist")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and re.fullmatch(r"yaleB\d+", p.name))
    if subjects is not None:
        wanted = [s if isinstance(s, str) else f"yaleB{int(s):02d}" for s in subjects]
        by_name = {p.name: p for p in folders}
        missing = [s for s in wanted if s not in by_name]
        if missing:
            raise ValueError(f"subjects {missing} not found under {root}")
        folders = [by_name[s] for s in wanted]
    if not folders:
        raise OSError(f"no yaleBxx subject folders under {root}")
    if size is not None:
        size = _check_size(size)

    images, labels, az, el, bad, names = [], [], [], [], [], []
    ambient = {}
    shape = None
    for k, folder in enumerate(folders):
        n_lit = 0
        for path in sorted(folder.iterdir()):
            parsed = parse_yaleb_name(path.name)
            if parsed is None:
                continue
            subject, a, e, is_bad = parsed
            if subject != folder.name:
                raise OSError(f"{path} does not belong in folder {folder.name}")
            n_lit += 1
            if is_bad and not include_bad:
                continue
            img = _read_pgm(path)
            if shape is None:
                shape = img.shape
            elif img.shape != shape:
                raise OSError(f"{path} has shape {img.shape}; the other images have {shape}")
            images.append(_resize(img, size))
            labels.append(k)
            az.append(a)
            el.append(e)
            bad.append(is_bad)
            names.append(path.name)
        if n_lit == 0:
            raise OSError(f"no lit images yaleBxx_P00A...E....pgm in {folder}")
        amb_path = folder / f"{folder.name}_P00_Ambient.pgm"
        if amb_path.exists():
            amb = _read_pgm(amb_path)
            if amb.shape == shape:
                ambient[folder.name] = _resize(amb, size)
    return YaleBSet.from_angles(
        np.stack(images),
        tuple(p.name for p in folders),
        labels,
        az,
        el,
        bad=bad,
        names=names,
        ambient=ambient,
    )
