"""The booth's normal stage: find the face and its distance on a coarse look-up, then one
near-light corrected look-up of the whole frames (:func:`booth_normals`).

Pure array code on ambient-free frames and an EBPS calibration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from reconstruct._depth import estimate_distance
from reconstruct._ebps import Calibration, default_dark_threshold, ebps_normals
from reconstruct._mask import weight_mask
from reconstruct._nearlight import NearLights


class BoothNormalsError(ValueError):
    """:func:`booth_normals` found no face (``step`` ``"mask"``) or could not measure its
    distance (``step`` ``"distance"``)."""

    def __init__(self, message: str, *, step: str):
        super().__init__(message)
        self.step = step


@dataclass(frozen=True)
class BoothNormals:
    """Result of :func:`booth_normals`.

    Attributes
    ----------
    result : EBPSResult
        The look-up of the whole frames: near-light corrected within the margin of the
        coarse face mask, far-light elsewhere.
    distance_m : float
        The face's distance the correction used (metres along the optical axis).
    estimate : DistanceEstimate or None
        The photometric search, when it ran (no ``distance_m`` given).
    coarse_face : ndarray of shape (ceil(H / stride), ceil(W / stride)) of bool
        The weight mask of the coarse look-up (the face; on whole frames also the neck
        and clothes that the sampling joins to it).
    near_region : ndarray of shape (H, W) of bool
        The pixels that got the near-light correction.
    """

    result: object
    distance_m: float
    estimate: object
    coarse_face: np.ndarray
    near_region: np.ndarray


def booth_normals(
    frames,
    calibration: Calibration,
    lights: NearLights,
    *,
    distance_m: float | None = None,
    initial_distance_m: float = 2.0,
    search_span: tuple[float, float] = (-0.4, 0.4),
    stride: int = 4,
    distance_stride: int = 2,
    margin_px: int = 7,
    mask_sigma: float = 0.02,
    coarse_min_weight: float = 0.3,
    n_coarse: int = 7,
    n_fine: int = 5,
    method: str = "grid",
    implementation: str = "numba",
) -> BoothNormals:
    """The booth's normal stage: where the face is and how far, then one look-up.

    1. A far-light look-up of every ``stride``-th pixel (a camera of focal
       ``f / stride``) and its weight mask find the face.
    2. :func:`reconstruct.estimate_distance` on every ``distance_stride``-th pixel of
       that coarse face, over ``initial_distance_m * exp(search_span)`` (unless
       ``distance_m`` is given).
    3. One look-up of the whole frames, near-light corrected at that distance within
       ``margin_px`` plus one coarse cell of the coarse face, far-light elsewhere.

    The coarse pass costs about a sixteenth of a full look-up at ``stride=4`` and spares
    the full far-light look-up and weight mask that a correction restricted to the face
    needs otherwise; the dark threshold is that of the coarse pixels (the same
    percentile, of a sixteenth of the pixels). The coarse sampling breaks the thin line
    of zero weight under the jaw, so the coarse mask takes in the neck and clothes: they
    are corrected too (at nearly the face's depth) and, on the synthetic booth, moved the
    distance by under 2 % (as much as the face alone at full resolution).

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Ambient-free frames (NaN where saturated), lights in the calibration's order.
    calibration : Calibration
    lights : NearLights
        Principal point in the coordinates of ``frames``.
    distance_m : float, optional
        A known distance (a range sensor, the rig's nominal one): no search.
    initial_distance_m : float
        Centre of the searched range (the rig's nominal subject distance).
    search_span : (float, float)
        The searched range, as natural logarithms of the ratio to ``initial_distance_m``.
    stride, distance_stride : int
        Subsampling of the coarse pass, and of the coarse face for the distance.
    n_coarse, n_fine : int
        Distances of :func:`reconstruct.estimate_distance`'s two scans. Its coarse scan
        over the +-40 % range is 7 distances (steps of 14 %), not its default 13: on 12
        walkers of each of two booth seeds (0 and 7) the normals were as good (2.21 and
        2.22 deg against 2.25 and 2.24) and the scan costs 9 look-ups instead of 15.
        Five (steps of 22 %) were as good on those walkers but not on the demo's: two
        of its eight walkers were then misidentified, none with seven.
    margin_px : int
        Margin of the corrected region around the coarse face, in full-frame pixels.
    mask_sigma : float
        Noise level of the coarse weight mask.

    Returns
    -------
    BoothNormals

    Raises
    ------
    BoothNormalsError
        When the coarse pass finds no face (``step`` ``"mask"``) or too little of it for
        the distance (``step`` ``"distance"``).
    """
    for name, value in (("stride", stride), ("distance_stride", distance_stride)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
    _, h, w = frames.shape
    coarse_frames = frames[:, ::stride, ::stride]
    dark = default_dark_threshold(coarse_frames)
    face = _coarse_face(
        coarse_frames, calibration, (h, w), stride, dark, mask_sigma, coarse_min_weight,
        method, implementation,
    )  # fmt: skip
    estimate = None
    if distance_m is None:
        estimate = _search_distance(
            coarse_frames, calibration, lights, face, stride, dark,
            initial_distance_m=initial_distance_m, search_span=search_span,
            distance_stride=distance_stride, n_coarse=n_coarse, n_fine=n_fine,
        )  # fmt: skip
        distance_m = estimate.distance_m
    near_region = _near_region(face, stride, margin_px, (h, w))
    result = ebps_normals(
        frames,
        calibration,
        dark_threshold=dark,
        method=method,
        implementation=implementation,
        near_lights=lights,
        depth=distance_m,
        near_mask=near_region,
    )
    return BoothNormals(
        result=result,
        distance_m=float(distance_m),
        estimate=estimate,
        coarse_face=face,
        near_region=near_region,
    )


def _coarse_face(
    coarse_frames, calibration, full_shape, stride, dark, mask_sigma, min_weight, method,
    implementation,
):  # fmt: skip
    """The face of a far-light look-up of the subsampled frames (its weight mask)."""
    h, w = full_shape
    coarse = ebps_normals(
        coarse_frames,
        calibration,
        dark_threshold=dark,
        method=method,
        implementation=implementation,
    )
    # the full frames' opening (5 px) is below a coarse pixel: only the closing stays
    wm = weight_mask(
        coarse_frames,
        coarse.normals,
        coarse.residual,
        sigma=mask_sigma,
        centre=(w / 2 / stride, h / 2 / stride),
        open_size=0,
        close_size=2,
        min_weight=min_weight,
    )
    face = wm.mask & coarse.valid
    if not face.any():
        raise BoothNormalsError("no reliable face pixels in the coarse look-up", step="mask")
    return face


def _search_distance(
    coarse_frames, calibration, lights, face, stride, dark, *, initial_distance_m,
    search_span, distance_stride, n_coarse, n_fine,
):  # fmt: skip
    """The photometric distance of the coarse face, on the coarse frames' camera."""
    ppx, ppy = lights.principal_point
    coarse_lights = replace(
        lights, focal=lights.focal / stride, principal_point=(ppx / stride, ppy / stride)
    )
    try:
        return estimate_distance(
            coarse_frames, calibration, coarse_lights, face, initial_distance_m,
            log_span=search_span, stride=distance_stride, dark_threshold=dark,
            n_coarse=n_coarse, n_fine=n_fine,
        )  # fmt: skip
    except ValueError as exc:
        raise BoothNormalsError(str(exc), step="distance") from None


def _near_region(face, stride, margin_px, full_shape) -> np.ndarray:
    """The full-frame pixels within ``margin_px`` plus one coarse cell of the coarse face."""
    h, w = full_shape
    # each coarse pixel stands for the stride x stride block it starts
    gh, gw = face.shape
    block = cv2.resize(
        face.view(np.uint8), (gw * stride, gh * stride), interpolation=cv2.INTER_NEAREST
    )[:h, :w]
    size = 2 * (int(margin_px) + stride) + 1
    square = cv2.getStructuringElement(cv2.MORPH_RECT, (size, size))
    return cv2.dilate(block, square).view(bool)
