"""Calibrating a rig from a frame set of its reference sphere."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture import FrameSet, Rig
from capture._ambient import subtract_ambient
from reconstruct import (
    Calibration,
    calibrate_sphere,
    find_sphere,
    render_virtual_sphere,
    sphere_normals,
)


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
):
    """EBPS calibration of ``rig`` from its reference sphere's frame set.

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
