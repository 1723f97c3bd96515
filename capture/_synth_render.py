"""The synthetic booth's renderer: near point lights, a glossy skin BRDF, shadows, noise.

Camera axes: x right, y up, z toward the viewer; the camera at the origin looks along
-z. A pixel (column c, row r) looks along ``((c - cx) / f, -(r - cy) / f, -1)``.

Per light the radiance of a surface point P with unit normal n, albedo rho, specular
strength k and Beckmann roughness m is::

    I = E / |L - P|^2 * [rho * max(n.l, 0) + k * F(v.h) / F0 * D_m(n.h) * G / (4 n.v)] * S + A

with l the unit vector toward the light at L, v toward the camera, h the half vector,
D_m the Beckmann distribution, G the Cook–Torrance masking term, F Schlick's Fresnel
term, S the cast-shadow factor (traced over the face's height field) and A the ambient
term, which is in every frame, the dark frame included. The sensor adds shot and read
noise and quantises to the bit depth.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from capture._sampling import remap_points
from capture._synth_face import NO_SURFACE, FaceGrid

F0_SKIN = 0.028
F0_PAINT = 0.045


def rotation_matrix(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Rotation from the face's local axes to camera axes.

    Yaw turns about y (positive: the face turns toward the image's right), pitch about x
    (positive: the face tilts up), roll about z (positive: counter-clockwise in the image).
    """
    # Intrinsic z-y'-x'' angles: the matrix Rz(roll) @ Ry(yaw) @ Rx(pitch).
    angles = [roll_deg, yaw_deg, pitch_deg]
    return Rotation.from_euler("ZYX", angles, degrees=True).as_matrix()


def pixel_rays(width: int, height: int, focal: float, cx: float, cy: float) -> np.ndarray:
    """Ray directions (H, W, 3) with z = -1 for every pixel."""
    cols, rows = np.meshgrid(
        np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64)
    )
    return np.stack([(cols - cx) / focal, -(rows - cy) / focal, -np.ones_like(cols)], axis=-1)


def _sample(grid: np.ndarray, gx, gy, *, border=NO_SURFACE) -> np.ndarray:
    """Bilinear samples of ``grid`` at (column, row) points ``gx, gy`` of any shape.

    Outside the grid the value is ``border``.
    """
    return remap_points(grid, gx, gy, border_value=border)


def cast_head(
    rays: np.ndarray, face: FaceGrid, rotation: np.ndarray, centre_m: np.ndarray, *, steps: int = 36
) -> np.ndarray:
    """Ray-cast the face's height field seen through ``rays``.

    Each ray is walked in ``steps`` steps from the plane just above the highest point of
    the face (in the face's axes) to 5 mm behind the head's centre, and the first step
    that goes below the surface is bisected 10 times. Only rays that pass over the
    bounding box of the head's grid cells are cast: any other ray sees only
    ``NO_SURFACE`` and cannot cross.

    Parameters
    ----------
    rays : ndarray of shape (H, W, 3)
        Ray directions in camera axes.
    face : FaceGrid
    rotation : ndarray of shape (3, 3)
        Face axes to camera axes.
    centre_m : ndarray of shape (3,)
        The head's centre in camera axes (metres).

    Returns
    -------
    t : ndarray of shape (H, W)
        Ray parameter of the hit (the point is ``t * ray``); NaN where the ray misses.
    """
    from capture._synth_kernels import head_rays, height_bound, march

    h, w, _ = rays.shape
    # Local coordinates along the ray: L(t) = R^T (t d - C) * 1000 = t * e - o.
    rt = rotation.T
    o = (rt @ centre_m) * 1000.0
    # The ray's w decreases with t (the face looks at the camera). Walk from w = w_top to
    # w = w_bottom and find the first crossing below the surface.
    valid = face.height > NO_SURFACE / 2
    w_top = float(face.height[valid].max()) + 2.0
    w_bot = -5.0
    # (u, v) box of the head's cells, two cells wider: a bilinear sample outside it reads
    # only NO_SURFACE cells.
    rows = np.flatnonzero(valid.any(axis=1))
    cols = np.flatnonzero(valid.any(axis=0))
    idx, e, t_top, t_bot = head_rays(
        np.ascontiguousarray(rays.reshape(-1, 3), dtype=np.float64),
        np.ascontiguousarray(rt),
        o,
        w_top,
        w_bot,
        face.u0 + face.step * (cols[0] - 2),
        face.u0 + face.step * (cols[-1] + 2),
        face.v0 - face.step * (rows[-1] + 2),
        face.v0 - face.step * (rows[0] - 2),
    )
    t_hit = np.full(h * w, np.nan)
    if idx.size:
        height = np.ascontiguousarray(face.height, dtype=np.float32)
        t_hit[idx] = march(
            e,
            t_top,
            t_bot,
            o,
            height,
            height_bound(height, np.float32(NO_SURFACE)),
            float(face.u0),
            float(face.v0),
            float(face.step),
            np.linspace(0.0, 1.0, steps),
            10,
            NO_SURFACE,
        )
    return t_hit.reshape(h, w)


def head_surface(rays, t, face: FaceGrid, rotation, centre_m) -> dict:
    """Hit points, normals and maps of the head at given ray hits.

    Parameters
    ----------
    rays : ndarray of shape (K, 3)
        Directions of rays that hit the head.
    t : ndarray of shape (K,)
        Their hits' ray parameters (from :func:`cast_head`).
    face, rotation, centre_m
        As for :func:`cast_head`.

    Returns
    -------
    dict
        ``point`` and ``normal`` (K, 3) in camera axes; ``albedo``, ``specular``,
        ``roughness`` (K,) float32; ``skin`` and ``hair`` (K,) bool; ``grid`` (K, 2): the
        hits' face-grid (column, row) coordinates.
    """
    from capture._synth_kernels import rotate

    point = rays * t[:, None]
    rt = rotation.T
    local = (rotate(point, np.ascontiguousarray(rt)) - (rt @ centre_m)) * 1000.0
    gx, gy = face.to_grid(local[:, 0], local[:, 1])
    n_local = face.local_normals()
    n_px = np.stack(
        [_sample(n_local[..., k], gx, gy, border=0.0) for k in range(3)], axis=-1
    ).astype(np.float64)
    n_cam = rotate(n_px, np.ascontiguousarray(rotation))
    n_cam /= np.maximum(np.linalg.norm(n_cam, axis=-1, keepdims=True), 1e-12)
    return {
        "point": point,
        "normal": n_cam,
        "albedo": _sample(face.albedo, gx, gy, border=0.0),
        "specular": _sample(face.specular, gx, gy, border=0.0),
        "roughness": _sample(face.roughness, gx, gy, border=0.3),
        "skin": _sample(face.skin.astype(np.float32), gx, gy, border=0.0) > 0.99,
        "hair": _sample(face.hair.astype(np.float32), gx, gy, border=0.0) > 0.5,
        "grid": np.stack([gx, gy], axis=-1),
    }


def ellipsoid_hit(rays, centre, axes):
    """Ray parameter of the first hit of an axis-aligned ellipsoid (NaN where missed)."""
    d = rays / axes
    c = centre / axes
    a = np.sum(d * d, axis=-1)
    b = -2.0 * np.sum(d * c, axis=-1)
    cc = np.sum(c * c) - 1.0
    disc = b * b - 4 * a * cc
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    t[disc < 0] = np.nan
    return t


def shadow_map(
    face: FaceGrid, direction_local: np.ndarray, *, scale: int = 2, max_mm: float = 40.0
) -> np.ndarray:
    """Cast-shadow factor on the face grid (1 lit, 0 shadowed) for a distant light.

    A grid point is in shadow when the height field rises above the ray toward the light
    anywhere within ``max_mm`` (horizontally). Traced on a grid ``scale`` times coarser.
    """
    hgt = face.height[::scale, ::scale].astype(np.float32)
    step = face.step * scale
    dl = np.asarray(direction_local, dtype=np.float64)
    horiz = np.hypot(dl[0], dl[1])
    lit = np.ones(hgt.shape, dtype=np.float32)
    if horiz < 1e-6 or dl[2] <= 0:
        return cv2.resize(lit, face.height.shape[::-1], interpolation=cv2.INTER_LINEAR)
    du, dv = dl[0] / horiz, dl[1] / horiz
    rise = dl[2] / horiz  # mm of height gained per mm travelled toward the light
    from capture._synth_kernels import shadow_step

    rows, cols = np.mgrid[0 : hgt.shape[0], 0 : hgt.shape[1]].astype(np.float32)
    blocked = np.zeros(hgt.shape, dtype=bool)
    n_steps = int(max_mm / step)
    for k in range(1, n_steps + 1):
        s = k * step
        gx = cols + np.float32(du * s / step)
        gy = rows - np.float32(dv * s / step)
        hs = _sample(hgt, gx, gy)
        shadow_step(blocked, hs, hgt, float(rise * s))
    lit[blocked] = 0.0
    lit = cv2.GaussianBlur(lit, (3, 3), 0)
    return cv2.resize(lit, face.height.shape[::-1], interpolation=cv2.INTER_LINEAR)


def _dot(a, b):
    return np.einsum("...i,...i->...", a, b)


def brdf_radiance(normal, to_light, to_view, albedo, specular, roughness, f0):
    """Per-pixel radiance factor (before irradiance) of the diffuse + Cook–Torrance BRDF."""
    nl = _dot(normal, to_light)
    nv = np.clip(_dot(normal, to_view), 1e-3, None)
    half = to_light + to_view
    half /= np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
    nh = np.clip(_dot(normal, half), 1e-6, 1.0)
    vh = np.clip(_dot(to_view, half), 1e-6, 1.0)
    m2 = roughness**2
    nh2 = nh * nh
    beckmann = np.exp((nh2 - 1.0) / (m2 * nh2)) / (np.pi * m2 * nh2 * nh2)
    geom = np.minimum(1.0, np.minimum(2 * nh * nv / vh, 2 * nh * np.clip(nl, 0, None) / vh))
    fresnel = f0 + (1.0 - f0) * (1.0 - vh) ** 5
    spec = specular * (fresnel / f0) * beckmann * geom / (4.0 * nv)
    lit = nl > 0
    return np.where(lit, albedo * nl + spec, 0.0)


def sensor(
    signal: np.ndarray,
    rng: np.random.Generator,
    *,
    bit_depth: int,
    full_well: float,
    read_noise: float,
):
    """Shot and read noise, clipping and quantisation; returns float32 in [0, 1].

    Per pixel: ``s = max(signal, 0)``, ``s + z * sqrt(s / full_well + read_noise**2)``
    with ``z`` from ``rng.normal(size=signal.shape)``, clipped to [0, 1] and rounded to
    the ``2**bit_depth - 1`` codes.
    """
    from capture._synth_kernels import sensor_codes

    signal = np.ascontiguousarray(signal, dtype=np.float64)
    noise = rng.normal(size=signal.shape)
    return sensor_codes(
        signal, noise, float(full_well), float(read_noise) ** 2, float(2**bit_depth - 1)
    )
