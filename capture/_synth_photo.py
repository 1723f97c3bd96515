"""Ordinary photos of synthetic walkers: one grey camera frame under a distant lamp.

The booth's own captures light the face with its near LEDs; these photos light it with a
lamp the booth never used (a distant light in any direction in front of the face) plus
the session's room light, through the same camera and sensor model. They are the probes
of recognition from one 2-D image (illumination cones).
"""

from __future__ import annotations

import numpy as np

from _checks import check_array
from capture._synth import SyntheticBooth, _sample_grid
from capture._synth_face import build_face
from capture._synth_render import brdf_radiance, rotation_matrix, sensor, shadow_map

DEFAULT_LAMP_IRRADIANCE = 0.22


def render_photo(
    booth: SyntheticBooth,
    subject: int,
    session: int,
    light,
    *,
    irradiance: float = DEFAULT_LAMP_IRRADIANCE,
    ambient: float | None = None,
    seed: int = 0,
):
    """One grey photo of a synthetic walker under a distant lamp and the room light.

    Parameters
    ----------
    booth : SyntheticBooth
        The booth whose people, camera and sensor are used.
    subject, session : int
        Who, and which pass (its pose, expression, distance and room light; no motion).
    light : array_like of shape (3,)
        Direction toward the lamp in camera axes (x right, y up, z toward the camera);
        normalised here.
    irradiance : float
        The lamp's irradiance in the booth's radiance units (the default gives a frontal
        skin pixel about half of full scale).
    ambient : float, optional
        Room-light level (default: the session's, as in its booth capture).
    seed : int
        Seed of the sensor noise (deterministic).

    Returns
    -------
    image : ndarray of shape (H, W), float32
        Linear grey values in [0, 1] (the rig's image size, e.g. 480 x 640).
    truth : GroundTruth
        The geometry the photo shows.
    """
    if not isinstance(booth, SyntheticBooth):
        raise ValueError(f"booth must be a SyntheticBooth; got {type(booth).__name__}")
    d = check_array("light", light, shape=(3,), finite=True, dtype=float)
    norm = float(np.linalg.norm(d))
    if norm == 0:
        raise ValueError("light must be a non-zero 3-vector; got (0, 0, 0)")
    d = d / norm
    if not (np.isfinite(irradiance) and irradiance >= 0):
        raise ValueError(f"irradiance must be a non-negative number; got {irradiance!r}")
    p = booth.session_parameters(subject, session, motion=False)
    if ambient is not None:
        if not (np.isfinite(ambient) and ambient >= 0):
            raise ValueError(f"ambient must be a non-negative number; got {ambient!r}")
        p = dict(p, ambient=float(ambient))
    face = build_face(booth.identity(subject), p["expression"])
    rot = rotation_matrix(p["yaw"], p["pitch"], p["roll"])
    centre = np.array([p["offset_m"][0], p["offset_m"][1], -p["distance_m"]])
    scene = booth._scene(face, rot, centre, p["clothes_albedo"])
    truth = booth._truth(scene, subject, session, p, centre)
    to_light = np.broadcast_to(d, scene["point"].shape)
    to_view = -scene["point"] / np.linalg.norm(scene["point"], axis=-1, keepdims=True)
    rad = brdf_radiance(
        scene["normal"],
        to_light,
        to_view,
        scene["albedo"],
        scene["specular"],
        scene["roughness"],
        scene["f0"],
    )
    shade = np.ones(rad.shape)
    if scene["grid"] is not None:
        local = shadow_map(face, rot.T @ d)
        g = scene["grid"]
        s = _sample_grid(local, g[..., 0], g[..., 1])
        shade = np.where(scene["head"], s, 1.0)
    direct = float(irradiance) * rad * shade
    signal = booth.exposure * (direct + booth._ambient(scene, p["ambient"]))
    rng = np.random.default_rng(np.random.SeedSequence([booth.seed, int(subject), int(seed), 7]))
    image = sensor(
        signal,
        rng,
        bit_depth=booth.bit_depth,
        full_well=booth.full_well,
        read_noise=booth.read_noise,
    )
    return image, truth
