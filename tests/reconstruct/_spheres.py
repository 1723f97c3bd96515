"""Analytic sphere renders shared by the EBPS tests (Lambertian and glossy)."""

from __future__ import annotations

import numpy as np

from reconstruct import sphere_normals

LIGHTS = np.array([[0.5, 0.4, 0.77], [-0.5, 0.42, 0.76], [0.45, -0.45, 0.77], [-0.44, -0.5, 0.74]])
LIGHTS = LIGHTS / np.linalg.norm(LIGHTS, axis=1, keepdims=True)


def shade(normals, lights=LIGHTS, *, gloss=0.0, roughness=0.3):
    """Lambertian plus a Beckmann lobe (orthographic view along +z): shape (m, P)."""
    v = np.array([0.0, 0.0, 1.0])
    out = []
    for light in lights:
        nl = np.clip(normals @ light, 0, None)
        half = (light + v) / np.linalg.norm(light + v)
        cos2 = np.clip(normals @ half, 1e-6, 1) ** 2
        lobe = np.exp(-(1 - cos2) / cos2 / roughness**2) / (np.pi * roughness**2 * cos2**2)
        nv = np.clip(normals[:, 2], 1e-3, None)
        out.append(nl + gloss * lobe * nl / (4 * nv) * (nl > 0))
    return np.array(out)


def render_sphere(size=160, radius=72.0, center=None, *, gloss=0.0, roughness=0.3, albedo=1.0):
    """Frames (m, size, size), normals (size, size, 3) NaN outside, and the disc mask."""
    center = (size / 2 - 0.3, size / 2 + 0.2) if center is None else center
    n = sphere_normals((size, size), center, radius)
    disc = np.all(np.isfinite(n), axis=2)
    frames = np.zeros((len(LIGHTS), size, size))
    frames[:, disc] = albedo * shade(n[disc], gloss=gloss, roughness=roughness)
    return frames, n, disc


def angles_deg(a, b):
    """Angles in degrees between unit vectors (float64; atan2 form, exact near 0)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))
