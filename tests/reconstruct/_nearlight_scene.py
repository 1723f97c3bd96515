"""A sphere under near point lights seen through a pinhole: the near-light tests' scene."""

import numpy as np

FOCAL = 1800.0
SIZE = 240
PP = ((SIZE - 1) / 2, (SIZE - 1) / 2)
RADIUS = 0.06
LIGHTS = np.array(
    [[-0.74, 0.56, 0.10], [0.66, 0.62, 0.04], [0.78, -0.47, 0.12], [-0.61, -0.53, 0.0]]
)


def render_sphere(centre, gloss):
    """A sphere under near point lights, seen through a pinhole: frames, normals, depth."""
    cols, rows = np.meshgrid(np.arange(SIZE, dtype=float), np.arange(SIZE, dtype=float))
    rays = np.stack([(cols - PP[0]) / FOCAL, -(rows - PP[1]) / FOCAL, -np.ones_like(cols)], -1)
    c = np.asarray(centre, dtype=float)
    a = np.sum(rays**2, -1)
    b = np.sum(rays * c, -1)
    disc = b**2 - a * (c @ c - RADIUS**2)
    hit = disc > 0
    t = np.where(hit, (b - np.sqrt(np.where(hit, disc, 0))) / a, np.nan)
    point = rays * t[..., None]
    normal = (point - c) / RADIUS
    view = -point / np.linalg.norm(point, axis=-1, keepdims=True)
    frames = np.zeros((len(LIGHTS), SIZE, SIZE))
    for i, pos in enumerate(LIGHTS):
        to_l = pos - point
        r2 = np.sum(to_l**2, -1)
        lv = to_l / np.sqrt(r2)[..., None]
        nl = np.clip(np.sum(normal * lv, -1), 0, None)
        half = lv + view
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        cos2 = np.clip(np.sum(normal * half, -1), 1e-6, 1) ** 2
        lobe = np.exp(-(1 - cos2) / cos2 / 0.3**2) / (np.pi * 0.09 * cos2**2)
        nv = np.clip(np.sum(normal * view, -1), 1e-3, None)
        frames[i] = np.where(hit, (nl + gloss * lobe * nl / (4 * nv)) / r2, 0.0)
    normal[~hit] = np.nan
    return frames, normal, np.where(hit, t, np.nan), hit
