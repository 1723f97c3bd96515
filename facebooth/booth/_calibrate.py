"""Calibrating a rig from a frame set of its reference sphere."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture import FrameSet, Rig
from capture._ambient import subtract_ambient
from reconstruct import (
    Calibration,
    CalibrationFigures,
    calibrate_sphere,
    calibration_figures,
    circle_in_frame,
    find_sphere,
    render_virtual_sphere,
    sphere_normals,
)

# The limits a calibration must meet before it is stored (checked in this order; the
# first that fails is named), chosen from the figures of reconstruct.calibration_figures
# measured on good spheres (synthetic booth spheres seeds 0-7 and five variants: matte,
# r 45/80 mm, 1.8 m, ambient 0.08; Seitz's gray sphere and the DiLiGenT ball with their masks) against
# bad inputs (a face frame set, a light that did not fire, one light's frame shifted by
# 1-10 px or blurred, the sphere stretched into an ellipse): the figures come from
# docs/quality_gates/measure_calibration.py. A frame blurred by up to sigma = 4 px passes
# every check, and its figures are those of a good sphere.
#
# Outline residual over the radius. Good: synthetic 0.20-0.38 % (0.20-0.23 px), Seitz gray
# 0.15 %, DiLiGenT ball 0.25 %. Bad: a face 22-34 % (37-59 px), an ellipse stretched by
# 5 % 1.7 %, one frame shifted by 5 px 1.16 % (10 px: 2.1 %). An outline off by 1 % of
# the radius turns the normals at the fitted rim (0.96 r) by about 2 degrees, as much as
# the look-up's own error there: 1 %, 2.6x the worst good sphere.
OUTLINE_LIMIT = 0.01
# Each light's level on the sphere over the median light's. Good: 0.93-1.09 (synthetic,
# Seitz, DiLiGenT). A light that did not fire: 0.005 (its frame is noise). Half the
# median level costs a light one bit of its signal; 0.2 costs more than two, and a
# flash that weak has failed.
LIGHT_LEVEL_LIMIT = 0.2
# Shading-fit RMS residual of each light over its level. Good: synthetic 0.009-0.011,
# Seitz gray 0.011-0.015. Bad: a face 0.11-0.16, one frame shifted by 10 px 0.029,
# an ellipse x1.3 0.033. The DiLiGenT ball gives 0.07-0.24: its highlights are narrower
# than a degree-6 basis represents, so it is refused here (a booth's sphere must be
# painted semi-glossy, as Saracchini et al.'s was). 0.05: 3.3x Seitz's worst light.
FIT_RESIDUAL_LIMIT = 0.05
# RMS of the virtual reference sphere minus the real frame over the real frame's RMS,
# per light, on the fitted pixels. Good: synthetic 0.014-0.018, Seitz gray 0.018-0.021.
# Bad: a face 0.24-0.41, a dead light 0.70, one frame shifted by 10 px 0.047, an ellipse
# x1.3 0.046 (the DiLiGenT ball 0.11-0.41, see above). 0.08: 3.8x Seitz's worst light.
VIRTUAL_LIMIT = 0.08
# Half-sphere self-test (checkerboard of 8 px squares): mean angular error in degrees.
# Good: synthetic 0.92-1.22, Seitz gray 0.74, DiLiGenT ball 1.41 (median 0.16). Bad: a
# face 40-51, an ellipse x1.3 5.0, one frame shifted by 10 px 2.8. 3 degrees: 2x the
# worst good sphere, 2.5x the booth's own (synthetic) sphere.
HALF_SPHERE_LIMIT_DEG = 3.0


class CalibrationRefused(ValueError):
    """A sphere calibration that failed a check; nothing was stored or written.

    Attributes
    ----------
    check : str
        The failed check's name.
    figures : CalibrationFigures or None
        All the figures; None when the outline failed (nothing else is measured on a
        frame set whose sphere was not found).
    """

    def __init__(self, message: str, check: str, figures: CalibrationFigures | None):
        super().__init__(f"calibration refused: {message}")
        self.check = check
        self.figures = figures


def calibration_limits() -> dict:
    """The limits of :func:`check_calibration`, as stored with a calibration."""
    return {
        "outline_rms_relative": OUTLINE_LIMIT,
        "light_level_relative": LIGHT_LEVEL_LIMIT,
        "fit_residual_relative": FIT_RESIDUAL_LIMIT,
        "virtual_rms_relative": VIRTUAL_LIMIT,
        "half_sphere_deg": HALF_SPHERE_LIMIT_DEG,
    }


def outline_failures(rms_px: float, radius_px: float, in_frame: bool) -> list[str]:
    """The messages of the outline's failed checks: its residual, then the circle in the
    frames (to a pixel; a sphere cut by the frame's edge has no limb there to fit)."""
    out = []
    if not rms_px / radius_px <= OUTLINE_LIMIT:
        out.append(
            f"sphere outline residual {rms_px:.2f} px "
            f"(limit {OUTLINE_LIMIT * radius_px:.2f} px, {100 * OUTLINE_LIMIT:g}% of the radius)"
        )
    if not in_frame:
        out.append(
            f"sphere outline of radius {radius_px:.1f} px reaches past the frames' edge "
            "(it must lie within them)"
        )
    return out


def calibration_failures(figures: CalibrationFigures, light_ids) -> list[tuple[str, str]]:
    """``(check, message)`` of every failed check, in the order of the checks."""
    ids = list(light_ids) or [f"L{i + 1}" for i in range(figures.fit_residual.shape[0])]
    out = [
        ("sphere outline", m)
        for m in outline_failures(figures.outline_rms_px, figures.radius_px, figures.in_frame)
    ]
    for name, values, limit, what in (
        ("light level", figures.light_level, LIGHT_LEVEL_LIMIT, "level of light {} on the sphere {:.3f} of the median light's (at least {:g})"),
        ("shading fit", figures.fit_residual, FIT_RESIDUAL_LIMIT, "shading-fit residual of light {} {:.3f} of its level (limit {:g})"),
        ("virtual sphere", figures.virtual_rms, VIRTUAL_LIMIT, "virtual reference sphere of light {} differs from the real frame by {:.3f} RMS (relative; limit {:g})"),
    ):  # fmt: skip
        bad = values < limit if name == "light level" else ~(values <= limit)
        if np.any(bad):
            worst = int(
                np.argmin(values)
                if name == "light level"
                else np.nanargmax(np.where(np.isnan(values), np.inf, values))
            )
            out.append((name, what.format(ids[worst], float(values[worst]), limit)))
    if not figures.half_sphere_deg <= HALF_SPHERE_LIMIT_DEG:
        out.append((
            "half-sphere self-test",
            f"half-sphere self-test error {figures.half_sphere_deg:.2f} deg "
            f"(limit {HALF_SPHERE_LIMIT_DEG:g} deg)",
        ))  # fmt: skip
    return out


def calibrate_rig(
    sphere: FrameSet,
    rig: Rig,
    *,
    degree: int = 6,
    table_size: int = 10000,
    albedo: float = 1.0,
    rim: float = 0.04,
    source: str | None = None,
    sphere_radius_m: float | None = None,
    check: bool = True,
):
    """EBPS calibration of ``rig`` from its reference sphere's frame set, checked.

    The dark frame is subtracted, the sphere's outline found, perspective sphere normals
    computed with the rig's camera, and the shading functions fitted; pixels within the
    saturation margin are left out of the fit. The sphere's physical radius (given, or the
    frame set's ``meta["radius_m"]``) is kept in the calibration's metadata: it places the
    sphere in 3-D for the near-light correction of the pipeline.

    Returns
    -------
    calibration : Calibration
    outline : SphereOutline
    frames : ndarray of shape (n_lights, H, W)
        The ambient-free sphere frames.
    """
    if sphere.rig != rig.name:
        raise ValueError(f"sphere frame set comes from rig {sphere.rig!r}, not {rig.name!r}")
    if tuple(sphere.light_ids) != tuple(rig.light_ids):
        raise ValueError(
            f"sphere frame set lights {list(sphere.light_ids)} differ from the rig's {list(rig.light_ids)}"
        )
    ambient_free, _ = subtract_ambient(sphere, allow_missing_dark=True)
    frames = ambient_free.frames
    outline = find_sphere(frames)
    if check:
        # nothing else is worth measuring on frames whose sphere was not found
        bad = outline_failures(
            outline.rms,
            outline.radius,
            circle_in_frame(outline.center, outline.radius, frames.shape[1:]),
        )
        if bad:
            raise CalibrationRefused(bad[0], "sphere outline", None)
    saturation = None
    if sphere.bit_depth is not None:
        dark_max = float(np.max(sphere.dark)) if sphere.dark is not None else 0.0
        saturation = 0.98 - dark_max
    meta = {"outline_rms_px": outline.rms}
    radius = sphere_radius_m if sphere_radius_m is not None else sphere.meta.get("radius_m")
    if radius is not None:
        if not (float(radius) > 0):
            raise ValueError(f"sphere_radius_m must be positive; got {radius!r}")
        meta["sphere_radius_m"] = float(radius)
    if source is not None:
        meta["source"] = source
    cal: Calibration = calibrate_sphere(
        frames,
        center=outline.center,
        radius=outline.radius,
        albedo=albedo,
        focal=rig.focal_px,
        principal_point=rig.principal_point,
        degree=degree,
        table_size=table_size,
        rim=rim,
        saturation=saturation,
        rig=rig.name,
        light_ids=sphere.light_ids,
        meta=meta,
    )
    if check:
        figures = calibration_figures(
            frames,
            cal,
            outline.rms,
            focal=rig.focal_px,
            principal_point=rig.principal_point,
            saturation=saturation,
        )
        failures = calibration_failures(figures, sphere.light_ids)
        if failures:
            raise CalibrationRefused(failures[0][1], failures[0][0], figures)
        cal.meta["checks"] = {
            "figures": figures.to_dict(sphere.light_ids),
            "limits": calibration_limits(),
        }
    return cal, outline, frames


@dataclass(frozen=True)
class VirtualSphereCheck:
    """The real sphere beside the one the calibration renders (the check of §5.7).

    Attributes
    ----------
    inside : ndarray of shape (H, W) of bool
        The sphere's pixels.
    virtual : ndarray of shape (n_lights, H, W)
        Each light's shading function rendered on the sphere's normals.
    difference : ndarray of shape (n_lights, H, W)
        ``|real - virtual|`` on the sphere, NaN elsewhere.
    top : ndarray of shape (n_lights,)
        Each real frame's 99.5th percentile on the sphere (the grey scale's top).
    mean_relative_error : ndarray of shape (n_lights,)
        Mean difference over the mean real value, per light.
    """

    inside: np.ndarray
    virtual: np.ndarray
    difference: np.ndarray
    top: np.ndarray
    mean_relative_error: np.ndarray


def virtual_sphere_check(
    calibration: Calibration, outline, frames, rig: Rig, *, albedo: float = 1.0
) -> VirtualSphereCheck:
    """Render the calibration on the sphere it came from and compare with the real frames.

    Parameters
    ----------
    calibration : Calibration
    outline : SphereOutline
        The sphere's outline in ``frames``.
    frames : ndarray of shape (n_lights, H, W)
        The ambient-free sphere frames (:func:`calibrate_rig`).
    rig : Rig
        Its camera places the sphere's normals.
    albedo : float
        The sphere's albedo.
    """
    normals = sphere_normals(
        frames.shape[1:],
        outline.center,
        outline.radius,
        focal=rig.focal_px,
        principal_point=rig.principal_point,
    )
    virtual = render_virtual_sphere(
        calibration.coefficients, calibration.degree, normals, albedo=albedo
    )
    inside = np.all(np.isfinite(normals), axis=2)
    diff = np.where(inside[None], np.abs(frames - virtual), np.nan)
    top = np.array([float(np.percentile(f[inside], 99.5)) for f in frames])
    rel = np.array(
        [
            float(np.nanmean(d[inside]) / max(np.mean(f[inside]), 1e-12))
            for d, f in zip(diff, frames, strict=True)
        ]
    )
    return VirtualSphereCheck(inside, virtual, diff, top, rel)
