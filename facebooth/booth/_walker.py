"""The capture pipeline of the booth: one walker's frame set to a :class:`Reconstruction`.

Stages (each timed): registration of the raw frames (the walker moves between the
flashes), ambient subtraction with the registered dark frame, face crop, EBPS normals
(near-light corrected at the face's photometric distance:
:func:`reconstruct.booth_normals`), the
weight mask, weighted Poisson integration. Pure computation on in-memory values;
the commands read and write the files around it.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

from capture import Crop, FrameSet, Rig
from capture._ambient import subtract_ambient
from capture._crop import apply_crop, crop_face
from capture._register import Registration, apply_registration, register_frames
from recognition import AlignedFace, CaptureQuality, QualityLimits, capture_quality
from reconstruct import (
    BoothNormalsError,
    Calibration,
    DistanceEstimate,
    EBPSResult,
    NearLights,
    Reconstruction,
    booth_normals,
    ebps_normals,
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
    """A frame set that cannot be reconstructed (too dark, no face, wrong calibration).

    ``kept``: the outbox file that keeps its failed-capture event when the gallery could
    not store it (see :meth:`facebooth.booth.Booth.reconstruct`), else None.
    """

    kept = None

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


class StageTimer:
    """Wall-clock seconds of named stages, in the order they ran.

    ``with timer.stage("crop"): ...`` records the block's time under ``"crop"`` (a stage
    that raises records nothing).
    """

    def __init__(self):
        self.seconds: dict[str, float] = {}

    @contextmanager
    def stage(self, name: str):
        t0 = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t0


@dataclass(frozen=True)
class DistanceFigures:
    """The face's distance as measured two ways (metres along the optical axis).

    ``face_width_m`` is implied by the face's width in the image
    (:func:`estimate_mm_per_pixel`); ``photometric_m`` (with ``at_bound`` and ``pixels``
    of :func:`reconstruct.estimate_distance`) when the photometric search ran.
    """

    face_width_m: float
    photometric_m: float | None = None
    at_bound: bool | None = None
    pixels: int | None = None

    def to_dict(self) -> dict:
        out = {}
        if self.photometric_m is not None:
            out.update(photometric_m=self.photometric_m, at_bound=self.at_bound, pixels=self.pixels)
        out["face_width_m"] = self.face_width_m
        return out


@dataclass(frozen=True)
class PixelScale:
    """The reconstruction's scale: pixel size at the face, the distance, where it came from
    (``"photometric"``, ``"nominal"``, ``"given"`` or ``"face_width"``) and the projection
    the heights were integrated with."""

    mm_per_pixel: float
    distance_m: float
    source: str
    projection: str

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class WalkerDetails:
    """What :func:`reconstruct_walker` reports besides the reconstruction.

    Attributes
    ----------
    crop : capture.Crop
        The face box in the camera image and how it was found.
    registration : capture.Registration or None
        The motion registration (None when it was skipped).
    distance : DistanceFigures
    scale : PixelScale
    frames : ndarray of shape (n_lights, h, w)
        The registered, ambient-free, cropped frames.
    """

    crop: Crop
    registration: Registration | None
    distance: DistanceFigures
    scale: PixelScale
    frames: np.ndarray

    def registration_figures(self) -> dict | None:
        """The registration's method, residuals and shifts as plain numbers."""
        reg = self.registration
        if reg is None:
            return None
        return {
            "method": reg.method,
            "residual_before": [float(v) for v in reg.residual_before],
            "residual_after": [float(v) for v in reg.residual_after],
            "shift_px": [[float(w[0, 2]), float(w[1, 2])] for w in reg.warps],
        }

    def to_dict(self) -> dict:
        """``registration``, ``crop``, ``distance``, ``scale`` (plain values) and ``frames``."""
        return {
            "registration": self.registration_figures(),
            "crop": self.crop.to_dict(),
            "distance": self.distance.to_dict(),
            "scale": self.scale.to_dict(),
            "frames": self.frames,
        }


def reconstruct_walker(
    frameset: FrameSet,
    calibration: Calibration,
    rig: Rig,
    options: PipelineOptions | None = None,
    *,
    mm_per_pixel: float | None = None,
) -> tuple[Reconstruction, WalkerDetails]:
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
        On the cropped grid; ``timings`` holds each stage's seconds and their total.
    details : WalkerDetails

    Raises
    ------
    CaptureRejected
        With the stage and reason: calibration mismatch, no dark frame, no face, too
        dark, too little reliable face.
    """
    opts = options or PipelineOptions()
    check_calibration_matches(frameset, calibration)
    timer = StageTimer()
    with timer.stage("register"):
        reg = register_frames(frameset) if opts.register else None
        registered = apply_registration(frameset, reg) if reg is not None else frameset
    with timer.stage("ambient"):
        ambient_free, saturated = _subtract_ambient(registered)
    _check_signal(ambient_free.frames, opts.min_signal)
    with timer.stage("crop"):
        crop, cropped, sat = _crop(ambient_free, saturated, opts)
    frames = cropped.frames
    # saturated values are no observation: the look-ups skip them
    looked_up = np.where(sat, np.nan, frames) if sat.any() else frames
    known_distance = None if mm_per_pixel is None else mm_per_pixel * rig.focal_px / 1000.0
    with timer.stage("normals"):
        stage = _normals(looked_up, crop, calibration, rig, opts, known_distance)
    ebps = stage.ebps
    if ebps.valid.mean() < opts.min_mask_fraction:
        raise CaptureRejected(
            f"too dark: only {100 * ebps.valid.mean():.1f} % of the face box has a normal",
            "normals",
        )
    h, w = frames.shape[1:]
    with timer.stage("mask"):
        wm = weight_mask(
            np.nan_to_num(frames),
            ebps.normals,
            ebps.residual,
            sigma=opts.mask_sigma,
            centre=(w / 2, h / 2),
        )
    fraction = float(wm.mask.mean())
    if fraction < opts.min_mask_fraction:
        raise CaptureRejected(f"only {100 * fraction:.1f} % of the face box is reliable", "mask")
    width_mm_per_pixel, width_distance = estimate_mm_per_pixel(wm.mask, rig, opts.face_width_mm)
    scale = _pixel_scale(
        stage, rig, opts, known_distance, mm_per_pixel, width_mm_per_pixel, width_distance
    )
    # The closing fills small holes of the mask (nostrils, eye corners) that have no
    # normal; the integrated region is the part with one.
    mask = wm.mask & ebps.valid
    normals = np.where(mask[..., None], ebps.normals, np.nan)
    with timer.stage("integrate"):
        height = _integrate(normals, mask, wm.weight, crop, rig, opts, scale)
    timings = timer.seconds
    timings["total"] = float(sum(timings.values()))
    quality = _quality(cropped, crop, ebps, wm, fraction, scale.distance_m, stage.near_light)
    recon = Reconstruction(
        normals=normals.astype(np.float32),
        albedo=np.where(mask, ebps.albedo, np.nan).astype(np.float32),
        residual=ebps.residual.astype(np.float32),
        weight=np.where(mask, wm.weight, 0.0).astype(np.float32),
        mask=mask,
        height=height.astype(np.float32),
        mm_per_pixel=float(scale.mm_per_pixel),
        timings=timings,
        quality=quality,
    )
    distance = _distance_figures(stage.estimate, width_distance)
    return recon, WalkerDetails(crop, reg, distance, scale, frames)


def walker_quality(
    reconstruction: Reconstruction, aligned: AlignedFace, limits: QualityLimits | None = None
) -> CaptureQuality:
    """The capture quality of a walker's reconstruction and its aligned face.

    See :func:`recognition.capture_quality` (coverage of the canonical face region, mask
    fraction, mirror asymmetry, photometric residual) for the figures and the limits.
    """
    return capture_quality(aligned, reconstruction.mask, reconstruction.residual, limits=limits)


def check_enrolment_quality(quality: CaptureQuality) -> None:
    """Refuse a capture below the quality gate, naming its worst figure.

    Raises
    ------
    CaptureRejected
        Stage ``"quality"``: "capture quality too low for enrolment: coverage 62% (at
        least 80%); pass again".
    """
    if not quality.passed:
        raise CaptureRejected(
            f"capture quality too low for enrolment: {quality.failed[0]}; pass again", "quality"
        )


def _subtract_ambient(registered):
    try:
        return subtract_ambient(registered)
    except ValueError as exc:
        raise CaptureRejected(str(exc), "ambient") from None


def _check_signal(ambient_free_frames, min_signal: float) -> None:
    # The booth's own light must dominate somewhere: the brightest 1 % of pixels of the
    # ambient-free frames below ``min_signal`` of full scale means the flashes did not fire
    # (or the subject is far out of range); relative thresholds further on would not notice.
    signal = float(np.percentile(ambient_free_frames.max(axis=0), 99))
    if signal < min_signal:
        raise CaptureRejected(
            f"too dark: the booth's lights add at most {signal:.4f} of full scale "
            f"(at least {min_signal} expected); did the flashes fire?",
            "ambient",
        )


def _crop(ambient_free, saturated, opts):
    """The face box, the cropped frame set and its saturation mask."""
    try:
        crop = crop_face(ambient_free, detector=opts.crop_detector, pad=opts.crop_pad)
    except ValueError as exc:
        raise CaptureRejected(f"no face found ({exc})", "crop") from None
    return crop, apply_crop(ambient_free, crop), saturated[(slice(None), *crop.slices)]


@dataclass(frozen=True)
class _NormalsStage:
    ebps: EBPSResult
    corrected: bool  # near-light corrected
    distance_m: float | None  # the correction's distance
    scale_source: str | None  # where that distance came from
    estimate: DistanceEstimate | None
    near_light: str  # what the quality figures say of the correction


def _normals(looked_up, crop, calibration, rig, opts, known_distance) -> _NormalsStage:
    # Near lights: the sphere taught the shading at its own place; the face is elsewhere
    # (closer or farther, off the axis). The look-up divides out each light's fall-off
    # and turns its direction to the face's place, at the distance where the look-up's
    # residual is least (booth_normals: a coarse pass finds the face and that distance).
    sphere_radius = (
        calibration.meta.get("sphere_radius_m") if isinstance(calibration.meta, dict) else None
    )
    if not (opts.near_light and sphere_radius is not None):
        ebps = ebps_normals(
            looked_up,
            calibration,
            method=opts.lookup_method,
            refine=opts.lookup_refine,
            implementation=opts.implementation,
        )
        why = (
            "disabled"
            if not opts.near_light
            else "the calibration does not know the sphere's radius"
        )
        return _NormalsStage(ebps, False, None, None, None, f"off ({why})")
    lights = NearLights.from_calibration(
        calibration,
        rig.light_positions,
        sphere_radius_m=float(sphere_radius),
        focal=rig.focal_px,
        principal_point=rig.principal_point,
        frames_origin=(crop.box[0], crop.box[1]),
    )
    if known_distance is not None:
        source, fixed = "given", known_distance
    elif opts.photometric_distance:
        source, fixed = "photometric", None
    else:
        source, fixed = "nominal", rig.subject_distance_m
    try:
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
    except BoothNormalsError as exc:
        raise CaptureRejected(str(exc), exc.step) from None
    near = f"on (depth {stage.distance_m:.3f} m, {source})"
    return _NormalsStage(stage.result, True, stage.distance_m, source, stage.estimate, near)


def _pixel_scale(
    stage, rig, opts, known_distance, mm_per_pixel, width_mm_per_pixel, width_distance
) -> PixelScale:
    """The scale: the corrected look-up's distance, else a given one, else the face width's."""
    if stage.corrected:
        source, distance = stage.scale_source, stage.distance_m
        mm_per_pixel = distance * 1000.0 / rig.focal_px
    elif known_distance is not None:
        source, distance = "given", known_distance
    else:
        source = "face_width"
        mm_per_pixel, distance = width_mm_per_pixel, width_distance
    return PixelScale(mm_per_pixel, distance, source, opts.projection)


def _integrate(normals, mask, weight, crop, rig, opts, scale: PixelScale) -> np.ndarray:
    """Heights in mm toward the camera on the crop's grid."""
    if opts.projection == "perspective":
        # The camera is perspective and the face spans several degrees of view: the
        # normals give the log-depth's gradient along each pixel's ray, and the distance
        # (the depth's one free scale) is the one found above. Integrating them as if
        # orthographic bends the relief by a few per cent at the face's sides.
        k = rig.intrinsics.copy()
        k[0, 2] -= crop.box[0]
        k[1, 2] -= crop.box[1]
        relative = integrate(normals, mask, weight=weight, method=opts.integration, intrinsics=k)
        # each component has geometric-mean depth 1; heights toward the camera in mm
        return (1.0 - relative) * (scale.distance_m * 1000.0)
    height = integrate(normals, mask, weight=weight, method=opts.integration)
    return height * scale.mm_per_pixel


def _quality(cropped, crop, ebps, wm, fraction, distance, near_light) -> dict:
    return {
        **{k: v for k, v in cropped.meta.get("ambient", {}).items() if k != "subtracted"},
        "crop_method": crop.method,
        "mask_fraction": fraction,
        "valid_fraction": float(ebps.valid.mean()),
        "marked_fraction": float(ebps.marked.mean()),
        "median_residual": float(np.nanmedian(ebps.residual[wm.mask]))
        if wm.mask.any()
        else float("nan"),
        "distance_m": distance,
        "near_light": near_light,
    }


def _distance_figures(estimate, width_distance) -> DistanceFigures:
    if estimate is None:
        return DistanceFigures(width_distance)
    return DistanceFigures(width_distance, estimate.distance_m, estimate.at_bound, estimate.pixels)
