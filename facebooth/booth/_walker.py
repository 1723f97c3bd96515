"""The capture pipeline of the booth: one walker's frame set to a :class:`Reconstruction`.

Stages (each timed): registration of the raw frames (the walker moves between the
flashes), ambient subtraction with the registered dark frame, face crop, EBPS normals
(near-light corrected at the face's photometric distance: :func:`booth_normals`), the
weight mask, weighted Poisson integration. Pure computation on in-memory values;
the commands read and write the files around it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import cv2
import numpy as np

from capture import FrameSet, Rig
from capture._ambient import subtract_ambient
from capture._crop import apply_crop, crop_face
from capture._register import apply_registration, register_frames
from reconstruct import (
    Calibration,
    NearLights,
    Reconstruction,
    default_dark_threshold,
    ebps_normals,
    estimate_distance,
    integrate,
    weight_mask,
)

# Breadth of the reliable face region (the weight mask: skin from cheek to cheek at its
# widest rows; 95th percentile of the row widths), about 137 mm (+- 4 %) on the synthetic
# population, whose head breadths are those of adults. It
# sets the height's scale when no range is known, as PHOTOFACE normalised faces by size.
NOMINAL_FACE_WIDTH_MM = 137.0

PROJECTIONS = ("perspective", "orthographic")


class CaptureRejected(ValueError):
    """A frame set that cannot be reconstructed (too dark, no face, wrong calibration)."""

    def __init__(self, reason: str, stage: str):
        super().__init__(f"{stage}: {reason}")
        self.reason = reason
        self.stage = stage


@dataclass(frozen=True)
class PipelineOptions:
    """Options of :func:`reconstruct_walker` (defaults are the booth's).

    ``near_light`` corrects the look-up for the booth's near lights
    (:func:`booth_normals`; needs a calibration that knows its sphere's radius) at the
    face's distance: found photometrically (``photometric_distance``), or else the rig's
    nominal subject distance; a known ``mm_per_pixel`` given to
    :func:`reconstruct_walker` fixes it instead. Without the correction the pixel size
    comes from the face's width, taken as ``face_width_mm``.
    """

    register: bool = True
    crop_detector: str = "auto"
    crop_pad: float = 0.25
    lookup_method: str = "grid"
    lookup_refine: str = "affine"
    implementation: str = "numba"
    mask_sigma: float = 0.02
    integration: str = "poisson"
    projection: str = "perspective"
    min_mask_fraction: float = 0.02
    min_signal: float = 0.02
    near_light: bool = True
    photometric_distance: bool = True
    face_width_mm: float = NOMINAL_FACE_WIDTH_MM

    def __post_init__(self):
        if self.projection not in PROJECTIONS:
            raise ValueError(
                f"projection must be one of {', '.join(PROJECTIONS)}; got {self.projection!r}"
            )


def check_calibration_matches(frameset: FrameSet, calibration: Calibration) -> None:
    """Refuse a calibration made for another rig or another set of lights."""
    if calibration.rig and frameset.rig and calibration.rig != frameset.rig:
        raise CaptureRejected(
            f"calibration is for rig {calibration.rig!r}, the frame set comes from rig {frameset.rig!r}",
            "calibration",
        )
    n_cal = calibration.coefficients.shape[0]
    if n_cal != frameset.n_lights:
        raise CaptureRejected(
            f"calibration has {n_cal} lights, the frame set {frameset.n_lights}", "calibration"
        )
    cal_ids = tuple(getattr(calibration, "light_ids", ()) or ())
    if cal_ids and tuple(cal_ids) != tuple(frameset.light_ids):
        raise CaptureRejected(
            f"calibration lights {list(cal_ids)} differ from the frame set's {list(frameset.light_ids)}",
            "calibration",
        )


def estimate_mm_per_pixel(mask: np.ndarray, rig: Rig, face_width_mm: float) -> tuple[float, float]:
    """Pixel size at the face from the face's width in the image, and the distance it implies.

    The face's widest extent in ``mask`` (robust: the 95th percentile of the row widths)
    is taken as ``face_width_mm``.
    """
    widths = mask.sum(axis=1)
    widths = widths[widths > 0]
    if widths.size == 0:
        raise CaptureRejected("no face pixels to measure the head's width on", "scale")
    width_px = float(np.percentile(widths, 95))
    mm_per_pixel = face_width_mm / width_px
    distance_m = mm_per_pixel * rig.focal_px / 1000.0
    return mm_per_pixel, distance_m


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
    CaptureRejected
        When the coarse pass finds no face or too little of it for the distance.
    """
    for name, value in (("stride", stride), ("distance_stride", distance_stride)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1; got {value!r}")
    _, h, w = frames.shape
    coarse_frames = frames[:, ::stride, ::stride]
    dark = default_dark_threshold(coarse_frames)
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
        min_weight=coarse_min_weight,
    )
    face = wm.mask & coarse.valid
    if not face.any():
        raise CaptureRejected("no reliable face pixels in the coarse look-up", "mask")
    estimate = None
    if distance_m is None:
        ppx, ppy = lights.principal_point
        coarse_lights = replace(
            lights, focal=lights.focal / stride, principal_point=(ppx / stride, ppy / stride)
        )
        try:
            estimate = estimate_distance(
                coarse_frames, calibration, coarse_lights, face, initial_distance_m,
                log_span=search_span, stride=distance_stride, dark_threshold=dark,
                n_coarse=n_coarse, n_fine=n_fine,
            )  # fmt: skip
        except ValueError as exc:
            raise CaptureRejected(str(exc), "distance") from None
        distance_m = estimate.distance_m
    # each coarse pixel stands for the stride x stride block it starts
    gh, gw = face.shape
    block = cv2.resize(
        face.view(np.uint8), (gw * stride, gh * stride), interpolation=cv2.INTER_NEAREST
    )[:h, :w]
    size = 2 * (int(margin_px) + stride) + 1
    square = cv2.getStructuringElement(cv2.MORPH_RECT, (size, size))
    near_region = cv2.dilate(block, square).view(bool)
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


def reconstruct_walker(
    frameset: FrameSet,
    calibration: Calibration,
    rig: Rig,
    options: PipelineOptions | None = None,
    *,
    mm_per_pixel: float | None = None,
) -> tuple[Reconstruction, dict]:
    """Run the whole capture pipeline on one walker's frame set.

    Parameters
    ----------
    frameset : FrameSet
        Raw lit frames and the dark frame of one pass through the booth.
    calibration : Calibration
        The rig's active EBPS calibration.
    rig : Rig
        The booth's rig (for the scale estimate).
    options : PipelineOptions, optional
    mm_per_pixel : float, optional
        Known pixel size at the face (e.g. from a range sensor); estimated from the head's
        silhouette otherwise.

    Returns
    -------
    reconstruction : Reconstruction
        On the cropped grid.
    details : dict
        ``crop`` (box in the original image and method), ``registration`` figures,
        ``frames`` (the registered, ambient-free, cropped frames (n, h, w)), ``scale``.

    Raises
    ------
    CaptureRejected
        With the stage and reason: calibration mismatch, no dark frame, no face, too
        dark, too little reliable face.
    """
    opts = options or PipelineOptions()
    check_calibration_matches(frameset, calibration)
    timings = {}
    details = {}

    t0 = time.perf_counter()
    if opts.register:
        reg = register_frames(frameset)
        registered = apply_registration(frameset, reg)
        details["registration"] = {
            "method": reg.method,
            "residual_before": [float(v) for v in reg.residual_before],
            "residual_after": [float(v) for v in reg.residual_after],
            "shift_px": [[float(w[0, 2]), float(w[1, 2])] for w in reg.warps],
        }
    else:
        registered = frameset
        details["registration"] = None
    timings["register"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    try:
        ambient_free, saturated = subtract_ambient(registered)
    except ValueError as exc:
        raise CaptureRejected(str(exc), "ambient") from None
    timings["ambient"] = time.perf_counter() - t0
    # The booth's own light must dominate somewhere: the brightest 1 % of pixels of the
    # ambient-free frames below ``min_signal`` of full scale means the flashes did not fire
    # (or the subject is far out of range); relative thresholds further on would not notice.
    signal = float(np.percentile(ambient_free.frames.max(axis=0), 99))
    if signal < opts.min_signal:
        raise CaptureRejected(
            f"too dark: the booth's lights add at most {signal:.4f} of full scale "
            f"(at least {opts.min_signal} expected); did the flashes fire?",
            "ambient",
        )

    t0 = time.perf_counter()
    try:
        crop = crop_face(ambient_free, detector=opts.crop_detector, pad=opts.crop_pad)
    except ValueError as exc:
        raise CaptureRejected(f"no face found ({exc})", "crop") from None
    cropped = apply_crop(ambient_free, crop)
    sat = saturated[(slice(None), *crop.slices)]
    timings["crop"] = time.perf_counter() - t0
    details["crop"] = crop.to_dict()

    frames = cropped.frames
    # saturated values are no observation: the look-ups skip them
    looked_up = np.where(sat, np.nan, frames) if sat.any() else frames
    h, w = frames.shape[1:]

    # Near lights: the sphere taught the shading at its own place; the face is elsewhere
    # (closer or farther, off the axis). The look-up divides out each light's fall-off
    # and turns its direction to the face's place, at the distance where the look-up's
    # residual is least (booth_normals: a coarse pass finds the face and that distance).
    sphere_radius = (
        calibration.meta.get("sphere_radius_m") if isinstance(calibration.meta, dict) else None
    )
    known_distance = None if mm_per_pixel is None else mm_per_pixel * rig.focal_px / 1000.0
    details["distance"] = {}
    corrected = opts.near_light and sphere_radius is not None
    if corrected:
        t0 = time.perf_counter()
        x0, y0 = crop.box[0], crop.box[1]
        lights = NearLights.from_calibration(
            calibration,
            rig.light_positions,
            sphere_radius_m=float(sphere_radius),
            focal=rig.focal_px,
            principal_point=rig.principal_point,
            frames_origin=(x0, y0),
        )
        if known_distance is not None:
            scale_source, fixed = "given", known_distance
        elif opts.photometric_distance:
            scale_source, fixed = "photometric", None
        else:
            scale_source, fixed = "nominal", rig.subject_distance_m
        stage = booth_normals(
            looked_up,
            calibration,
            lights,
            distance_m=fixed,
            initial_distance_m=rig.subject_distance_m,
            mask_sigma=opts.mask_sigma,
            method=opts.lookup_method,
            implementation=opts.implementation,
        )
        ebps, distance = stage.result, stage.distance_m
        if stage.estimate is not None:
            details["distance"].update(
                photometric_m=stage.estimate.distance_m,
                at_bound=stage.estimate.at_bound,
                pixels=stage.estimate.pixels,
            )
        timings["normals"] = time.perf_counter() - t0
        near = f"on (depth {distance:.3f} m, {scale_source})"
    else:
        near = (
            "off (disabled)"
            if not opts.near_light
            else "off (the calibration does not know the sphere's radius)"
        )
        t0 = time.perf_counter()
        ebps = ebps_normals(
            looked_up,
            calibration,
            method=opts.lookup_method,
            refine=opts.lookup_refine,
            implementation=opts.implementation,
        )
        timings["normals"] = time.perf_counter() - t0
    if ebps.valid.mean() < opts.min_mask_fraction:
        raise CaptureRejected(
            f"too dark: only {100 * ebps.valid.mean():.1f} % of the face box has a normal",
            "normals",
        )
    t0 = time.perf_counter()
    wm = weight_mask(
        np.nan_to_num(frames),
        ebps.normals,
        ebps.residual,
        sigma=opts.mask_sigma,
        centre=(w / 2, h / 2),
    )
    timings["mask"] = time.perf_counter() - t0
    fraction = float(wm.mask.mean())
    if fraction < opts.min_mask_fraction:
        raise CaptureRejected(f"only {100 * fraction:.1f} % of the face box is reliable", "mask")
    width_mm_per_pixel, width_distance = estimate_mm_per_pixel(wm.mask, rig, opts.face_width_mm)
    details["distance"]["face_width_m"] = width_distance
    if corrected:
        mm_per_pixel = distance * 1000.0 / rig.focal_px
    elif known_distance is not None:
        scale_source, distance = "given", known_distance
    else:
        scale_source = "face_width"
        mm_per_pixel, distance = width_mm_per_pixel, width_distance

    # The closing fills small holes of the mask (nostrils, eye corners) that have no
    # normal; the integrated region is the part with one.
    mask = wm.mask & ebps.valid
    normals = np.where(mask[..., None], ebps.normals, np.nan)
    t0 = time.perf_counter()
    if opts.projection == "perspective":
        # The camera is perspective and the face spans several degrees of view: the
        # normals give the log-depth's gradient along each pixel's ray, and the distance
        # (the depth's one free scale) is the one found above. Integrating them as if
        # orthographic bends the relief by a few per cent at the face's sides.
        k = rig.intrinsics.copy()
        k[0, 2] -= crop.box[0]
        k[1, 2] -= crop.box[1]
        relative = integrate(normals, mask, weight=wm.weight, method=opts.integration, intrinsics=k)
        # each component has geometric-mean depth 1; heights toward the camera in mm
        height = (1.0 - relative) * (distance * 1000.0)
    else:
        height = integrate(normals, mask, weight=wm.weight, method=opts.integration)
        height = height * mm_per_pixel
    timings["integrate"] = time.perf_counter() - t0

    details["scale"] = {
        "mm_per_pixel": mm_per_pixel,
        "distance_m": distance,
        "source": scale_source,
        "projection": opts.projection,
    }
    height = height.astype(np.float32)
    quality = {
        **{k: v for k, v in cropped.meta.get("ambient", {}).items() if k != "subtracted"},
        "crop_method": crop.method,
        "mask_fraction": fraction,
        "valid_fraction": float(ebps.valid.mean()),
        "marked_fraction": float(ebps.marked.mean()),
        "median_residual": float(np.nanmedian(ebps.residual[wm.mask]))
        if wm.mask.any()
        else float("nan"),
        "distance_m": distance,
        "near_light": near,
    }
    timings["total"] = float(sum(timings.values()))
    recon = Reconstruction(
        normals=normals.astype(np.float32),
        albedo=np.where(mask, ebps.albedo, np.nan).astype(np.float32),
        residual=ebps.residual.astype(np.float32),
        weight=np.where(mask, wm.weight, 0.0).astype(np.float32),
        mask=mask,
        height=height,
        mm_per_pixel=float(mm_per_pixel),
        timings=timings,
        quality=quality,
    )
    details["frames"] = frames
    return recon, details
