"""The figures that tell a good sphere calibration from a bad one, before it is used.

A calibration fitted to frames that do not show a sphere (a face, a sphere that moved
between the flashes, a light that did not fire) still yields shading functions and a
table, and every later look-up through them is garbage. Four figures expose that:

- the **outline residual**: how far the outline points lie from the fitted circle
  (pixels, and relative to the radius), and whether that circle lies in the frames;
- the **light level** of each light on the sphere (the 99.5th percentile of its fitted
  samples) relative to the median light's: a light that did not fire shows as noise;
- the **shading-fit residual** of each light, relative to that light's level on the
  sphere, so that lights of different brightness are judged alike;
- the **virtual reference** (§5.7 of Saracchini et al. 2013): the fitted shading
  functions rendered on the sphere's normals against the real frames, the RMS of the
  difference over the RMS of the real frame on the fitted pixels, per light;
- the **half-sphere self-test**: calibrate on one colour of an interleaved checkerboard
  of the sphere's pixels and look up the normals of the other colour, whose true
  normals are the sphere's; the mean angular error in degrees (the calibrated colour
  covers every normal the test colour shows, so the test measures the model and the
  look-up, not an extrapolation).

Pure array code: no files, no printing. Axes: x right, y up, z toward the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from _checks import check_array
from reconstruct._accuracy import angular_error
from reconstruct._ebps import Calibration, calibrate_sphere, ebps_normals
from reconstruct._shading import render_virtual_sphere
from reconstruct._sphere import sphere_normals, sphere_sample_mask


@dataclass(frozen=True)
class CalibrationFigures:
    """The check figures of one sphere calibration (see the module's text).

    Attributes
    ----------
    outline_rms_px : float
        RMS distance of the outline points to the fitted circle, in pixels.
    radius_px : float
        The outline's radius in pixels.
    in_frame : bool
        Whether the fitted circle lies within the frames (to a pixel).
    light_level : ndarray of shape (n_lights,)
        Each light's level on the sphere over the median light's level.
    fit_residual : ndarray of shape (n_lights,)
        Each light's shading-fit RMS residual over its level on the sphere (99.5th
        percentile of its fitted samples); infinite for a light with no signal at all.
    virtual_rms : ndarray of shape (n_lights,)
        RMS of (real - virtual) over RMS of the real frame, on the fitted pixels.
    half_sphere_deg : float
        Mean angular error of the half-sphere self-test, in degrees (NaN when the test
        colour had no normal).
    half_sphere_median_deg : float
    half_sphere_pixels : int
        Test pixels that received a normal.
    half_sphere_coverage : float
        Share of the test pixels that received a normal.
    """

    outline_rms_px: float
    radius_px: float
    in_frame: bool
    light_level: np.ndarray
    fit_residual: np.ndarray
    virtual_rms: np.ndarray
    half_sphere_deg: float
    half_sphere_median_deg: float
    half_sphere_pixels: int
    half_sphere_coverage: float

    @property
    def outline_rms_relative(self) -> float:
        """The outline residual as a fraction of the radius."""
        return float(self.outline_rms_px / self.radius_px)

    def to_dict(self, light_ids=None) -> dict:
        """Plain numbers; per-light figures keyed by ``light_ids`` (default L1..Ln)."""
        ids = (
            list(light_ids)
            if light_ids
            else [f"L{i + 1}" for i in range(self.fit_residual.shape[0])]
        )
        return {
            "outline_rms_px": float(self.outline_rms_px),
            "outline_rms_relative": self.outline_rms_relative,
            "radius_px": float(self.radius_px),
            "in_frame": bool(self.in_frame),
            "light_level_relative": dict(zip(ids, map(float, self.light_level), strict=True)),
            "fit_residual_relative": dict(zip(ids, map(float, self.fit_residual), strict=True)),
            "virtual_rms_relative": dict(zip(ids, map(float, self.virtual_rms), strict=True)),
            "half_sphere_deg": float(self.half_sphere_deg),
            "half_sphere_median_deg": float(self.half_sphere_median_deg),
            "half_sphere_pixels": int(self.half_sphere_pixels),
            "half_sphere_coverage": float(self.half_sphere_coverage),
        }


def circle_in_frame(center, radius: float, shape) -> bool:
    """Whether the circle of ``center`` ``(cx, cy)`` and ``radius`` (pixels) lies within
    an image of ``shape`` ``(H, W)``, to a pixel."""
    cx, cy, r = float(center[0]), float(center[1]), float(radius)
    h, w = (int(s) for s in shape)
    return bool(cx - r >= -1.0 and cy - r >= -1.0 and cx + r <= w and cy + r <= h)


def checkerboard(shape, block: int = 8) -> np.ndarray:
    """Boolean ``(H, W)`` checkerboard of ``block`` x ``block`` squares (True on one colour).

    Parameters
    ----------
    shape : tuple of int
        ``(H, W)``.
    block : int
        Side of a square in pixels (at least 1).

    Returns
    -------
    ndarray of shape (H, W) of bool
    """
    if isinstance(block, bool) or not isinstance(block, int | np.integer) or block < 1:
        raise ValueError(f"block must be an integer >= 1; got {block!r}")
    rows, cols = np.mgrid[0 : int(shape[0]), 0 : int(shape[1])]
    return ((rows // block + cols // block) % 2) == 0


def calibration_figures(
    frames,
    calibration: Calibration,
    outline_rms_px: float,
    *,
    focal=None,
    principal_point=None,
    saturation=None,
    block: int = 8,
    table_size: int = 4000,
) -> CalibrationFigures:
    """The check figures of ``calibration``, fitted to ``frames`` of its sphere.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        The ambient-free sphere frames the calibration was fitted to.
    calibration : Calibration
        Made by :func:`calibrate_sphere` (its ``sphere`` holds the centre, radius, albedo,
        rim and shadow level used).
    outline_rms_px : float
        The outline fit's RMS residual (:attr:`SphereOutline.rms`).
    focal, principal_point : optional
        The camera the calibration's sphere normals were computed with.
    saturation : float, optional
        The saturation level the fit left out.
    block : int
        Checkerboard square of the half-sphere self-test, in pixels.
    table_size : int
        Signature table of the self-test's calibration (smaller than a booth's: the
        table's own spacing, about 1 degree at 4,000 normals, is far below what a bad
        calibration costs).

    Returns
    -------
    CalibrationFigures
    """
    arr = check_array("frames", frames, ndim=3).astype(np.float64)
    if not isinstance(calibration, Calibration):
        raise ValueError(f"calibration must be a Calibration; got {type(calibration).__name__}")
    if arr.shape[0] != calibration.n_lights:
        raise ValueError(
            f"frames must hold the calibration's {calibration.n_lights} lights; got {arr.shape[0]}"
        )
    sph = calibration.sphere
    center = (float(sph["center"][0]), float(sph["center"][1]))
    radius = float(sph["radius"])
    rim = float(sph.get("rim", 0.04))
    albedo = float(sph.get("albedo", 1.0))
    shadow_level = sph.get("shadow_level")
    h, w = arr.shape[1:]
    pixels, sample_ok = sphere_sample_mask(arr, center, radius, rim=rim, saturation=saturation)
    normals = sphere_normals((h, w), center, radius, focal=focal, principal_point=principal_point)
    virtual = render_virtual_sphere(
        calibration.coefficients, calibration.degree, normals, albedo=albedo
    )
    fit_rel = np.empty(arr.shape[0])
    virt_rel = np.empty(arr.shape[0])
    level = np.zeros(arr.shape[0])
    for i in range(arr.shape[0]):
        ok = sample_ok[i] & pixels
        real = arr[i][ok]
        top = float(np.percentile(real, 99.5)) if real.size else 0.0
        level[i] = top
        fit_rel[i] = calibration.residuals[i] / top if top > 0 else np.inf
        diff = real - virtual[i][ok]
        if shadow_level is not None:
            # censored as in the fit: a shadow sample the model renders as dark is met
            shadow = real <= float(shadow_level)
            diff = np.where(shadow & (virtual[i][ok] <= real), 0.0, diff)
        ref = float(np.sqrt(np.mean(real**2))) if real.size else 0.0
        virt_rel[i] = float(np.sqrt(np.mean(diff**2))) / ref if ref > 0 else np.inf
    median_level = float(np.median(level))
    level = level / median_level if median_level > 0 else np.zeros_like(level)
    in_frame = circle_in_frame(center, radius, (h, w))
    deg, med, n_ok, coverage = _half_sphere(
        arr, center, radius, normals, pixels, calibration, albedo, rim, saturation, block,
        table_size, focal, principal_point,
    )  # fmt: skip
    return CalibrationFigures(
        outline_rms_px=float(outline_rms_px),
        radius_px=radius,
        in_frame=in_frame,
        light_level=level,
        fit_residual=fit_rel,
        virtual_rms=virt_rel,
        half_sphere_deg=deg,
        half_sphere_median_deg=med,
        half_sphere_pixels=n_ok,
        half_sphere_coverage=coverage,
    )


def _half_sphere(
    frames, center, radius, normals, pixels, calibration, albedo, rim, saturation, block,
    table_size, focal, principal_point,
):  # fmt: skip
    """Calibrate on one checkerboard colour, look up the other; (mean, median, n, share)."""
    board = checkerboard(frames.shape[1:], block)
    train = pixels & board
    test = pixels & ~board
    n_test = int(test.sum())
    if n_test == 0 or int(train.sum()) < (calibration.degree + 1) ** 2:
        return float("nan"), float("nan"), 0, 0.0
    try:
        half = calibrate_sphere(
            frames,
            center=center,
            radius=radius,
            fit_mask=train,
            albedo=albedo,
            focal=focal,
            principal_point=principal_point,
            degree=calibration.degree,
            table_size=table_size,
            rim=rim,
            saturation=saturation,
        )
    except ValueError:
        # too few usable samples on one colour for some light: the test cannot be run,
        # which a good sphere never gives; reported as a failed test (no normal at all)
        return float("nan"), float("nan"), 0, 0.0
    res = ebps_normals(frames, half, mask=test)
    ok = test & res.valid
    if not ok.any():
        return float("nan"), float("nan"), 0, 0.0
    err = angular_error(res.normals[ok], normals[ok])
    return float(np.mean(err)), float(np.median(err)), int(ok.sum()), float(ok.sum() / n_test)
