"""The reconstruction weight mask (Saracchini et al. 2013, section 6.1).

Photometric stereo is trustworthy where the pixel is bright (high signal-to-noise ratio)
and its signature matches the shading model (small look-up residual). The weight of
pixel p is::

    w[p] = ||S[p]||^2 * exp(-delta^2 / 2),    delta = ||s[p] - t_r|| * ||S[p]|| / sigma

with S[p] the pixel's observation vector (one value per light), s[p] = S[p] / ||S[p]||
its signature, t_r the matched table signature and sigma the noise level of the
observations (same units as S). Then:

1. w = 0 where the normal's z component is below ``min_nz`` (epsilon_1, grazing);
2. w is normalised to [0, 1] (divided by its 95th percentile, clipped) and set to 0
   where below ``min_weight`` (epsilon_2);
3. grey-scale opening with a circular ``open_size`` kernel (removes thin bridges and
   speckle such as hair strands);
4. only the largest connected component of w > 0 that reaches within a quarter of the
   image's smaller side of the centre is kept (the face);
5. grey-scale closing with a circular ``close_size`` kernel (fills small holes: nostrils,
   eye corners).

The mask is ``w > 0`` after these steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from _checks import check_array, check_normals, check_same_shape


@dataclass(frozen=True, eq=False)
class WeightMask:
    """Result of :func:`weight_mask`.

    Attributes
    ----------
    weight : ndarray of shape (H, W)
        Final weights in [0, 1]; 0 outside the mask.
    mask : ndarray of shape (H, W), bool
        ``weight > 0``.
    raw_weight : ndarray of shape (H, W)
        Step-1 weights ``||S||^2 exp(-delta^2/2)`` (unnormalised, 0 where undefined).
    component_centre : tuple of float
        (column, row) the central component was chosen against.
    """

    weight: np.ndarray
    mask: np.ndarray
    raw_weight: np.ndarray
    component_centre: tuple


def _disk(size: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (int(size), int(size)))


def weight_mask(
    frames,
    normals,
    residual,
    *,
    sigma: float = 0.02,
    min_nz: float = 0.03,
    min_weight: float = 0.2,
    open_size: int = 5,
    close_size: int = 6,
    centre=None,
    scale_percentile: float = 95.0,
) -> WeightMask:
    """Weight map and mask of a reconstruction (see the module docstring).

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        The ambient-free observations S (linear intensities); a pixel with a non-finite
        value (NaN where saturated) gets no weight.
    normals : ndarray of shape (H, W, 3)
        Reconstructed normals (x right, y up, z toward the camera); NaN where undefined.
    residual : ndarray of shape (H, W)
        Look-up residual ``||s[p] - t_r||``; NaN where undefined.
    sigma : float
        Noise level of the observations, in the units of ``frames``.
    min_nz, min_weight : float
        epsilon_1 and epsilon_2.
    open_size, close_size : int
        Diameters in pixels of the circular opening and closing kernels (0 skips a step).
    centre : (float, float), optional
        (column, row) the kept component should be nearest to; default: the image centre.
    scale_percentile : float
        The step-1 weights are divided by this percentile of their positive values
        before the ``min_weight`` threshold. A high percentile is set by the brightest
        few per cent of the crop (eyes, highlights), and with the quadratic brightness
        term it then cuts dark skin out of the mask. On face crops of the synthetic booth
        (10 walkers each) the 99th kept 60 % of the true face on average (20 % at worst)
        for PCA faces and 76 % (65 %) for procedural ones, the 95th 77 % (64 %) and 87 %
        (77 %), both letting in under 4 % of non-face; the 90th let the neck and the
        clothes in on whole frames.

    Returns
    -------
    WeightMask
    """
    frames = check_array("frames", frames, ndim=3)
    normals = check_normals("normals", normals)
    residual = check_array("residual", residual, ndim=2)
    check_same_shape(frames=frames[0], normals=normals[..., 0], residual=residual)
    if not (np.isfinite(sigma) and sigma > 0):
        raise ValueError(f"sigma must be a positive number; got {sigma!r}")
    if not -1.0 <= min_nz <= 1.0:
        raise ValueError(f"min_nz must lie in [-1, 1]; got {min_nz!r}")
    if not 0.0 < scale_percentile <= 100.0:
        raise ValueError(f"scale_percentile must lie in (0, 100]; got {scale_percentile!r}")
    if not 0.0 <= min_weight <= 1.0:
        raise ValueError(f"min_weight must lie in [0, 1]; got {min_weight!r}")
    for name, value in (("open_size", open_size), ("close_size", close_size)):
        if int(value) != value or value < 0:
            raise ValueError(f"{name} must be a non-negative integer; got {value!r}")
    h, w = residual.shape
    f = frames if frames.dtype == np.float64 else frames.astype(np.float64)
    s2 = np.einsum("jhw,jhw->hw", f, f)  # ||S||^2
    # the normal's components one by one: a reduction over the last axis of 3 is slow
    nz = normals[..., 2]
    valid = np.isfinite(residual) & np.isfinite(s2) & np.isfinite(nz)
    valid &= np.isfinite(normals[..., 0]) & np.isfinite(normals[..., 1])
    keep = valid & (nz >= min_nz)
    s2 = np.where(keep, s2, 0.0)
    r = np.where(keep, residual, 0.0)
    # ||S||^2 exp(-delta^2 / 2) with delta = r ||S|| / sigma
    raw = s2 * np.exp((-0.5 / sigma**2) * (r * r) * s2)
    positive = raw[raw > 0]
    if positive.size == 0:
        empty = np.zeros((h, w), dtype=np.float32)
        return WeightMask(empty, empty > 0, raw.astype(np.float32), _centre(centre, w, h))
    scale = _percentile(positive, scale_percentile)
    weight = np.clip(raw / scale, 0.0, 1.0)
    weight[weight < min_weight] = 0.0
    weight = weight.astype(np.float32)
    if open_size:
        weight = cv2.morphologyEx(weight, cv2.MORPH_OPEN, _disk(open_size))
    c = _centre(centre, w, h)
    weight = np.where(_central_component(weight > 0, c), weight, 0.0).astype(np.float32)
    if close_size:
        weight = cv2.morphologyEx(weight, cv2.MORPH_CLOSE, _disk(close_size))
    return WeightMask(
        weight=weight, mask=weight > 0, raw_weight=raw.astype(np.float32), component_centre=c
    )


def _percentile(values: np.ndarray, q: float) -> float:
    """``np.percentile(values, q)`` (linear interpolation) from one partition.

    The partition at the upper order statistic leaves the lower one as the largest
    value before it (a partition at both took five times as long).
    """
    pos = q / 100.0 * (values.size - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, values.size - 1)
    part = np.partition(values, hi)
    b = float(part[hi])
    a = b if lo == hi else float(part[:hi].max())
    return a + (b - a) * (pos - lo)


def _centre(centre, w, h):
    if centre is None:
        return ((w - 1) / 2.0, (h - 1) / 2.0)
    cx, cy = (float(v) for v in centre)
    return (cx, cy)


def _central_component(binary: np.ndarray, centre, *, radius_fraction: float = 0.25) -> np.ndarray:
    """The largest connected component (8-neighbour) reaching near ``centre``.

    Candidates are the components that have a pixel within ``radius_fraction`` of the
    image's smaller side from ``centre``; the largest of them is the face. (The
    component *at* the centre is not enough: the crop's centre often falls on the nose,
    whose ridge of cast shadows and highlights can cut a small piece off the face.)
    Without a candidate, the component nearest the centre. Components smaller than
    0.5 % of the largest are ignored, so that a speck does not win.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros_like(binary)
    areas = stats[:, cv2.CC_STAT_AREA]
    big = areas >= 0.005 * areas[1:].max()
    big[0] = False  # the background
    cx, cy = centre
    radius = radius_fraction * min(binary.shape)
    # the labels within the disk around the centre (its bounding box only)
    r0, r1 = max(int(np.floor(cy - radius)), 0), min(int(np.ceil(cy + radius)) + 1, binary.shape[0])
    c0, c1 = max(int(np.floor(cx - radius)), 0), min(int(np.ceil(cx + radius)) + 1, binary.shape[1])
    if r0 < r1 and c0 < c1:
        yy, xx = np.ogrid[r0:r1, c0:c1]
        disk = (yy - cy) ** 2 + (xx - cx) ** 2 <= radius**2
        near = np.flatnonzero(np.bincount(labels[r0:r1, c0:c1][disk], minlength=n))
        near = near[big[near]]
    else:
        near = np.zeros(0, dtype=np.int64)
    if near.size:
        best = near[np.argmax(areas[near])]
        return labels == best
    rows, cols = np.nonzero(big[labels])
    nearest = np.argmin((rows - cy) ** 2 + (cols - cx) ** 2)
    return labels == labels[rows[nearest], cols[nearest]]
