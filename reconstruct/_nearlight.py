"""Near-light correction of EBPS: the booth's lights are close, the sphere was elsewhere.

The reference sphere teaches each light's shading ``L_i(n)`` *at the sphere's points*
``Q(n) = C + R n``. A face point ``P`` at another distance or off the axis sees light
``i`` with another irradiance (inverse-square falloff) and from another direction. With
``l_i(X)`` the unit vector from ``X`` toward light ``i`` and ``R_i`` the rotation taking
``l_i(P)`` to ``l_i(Q)``, a surface of normal ``n`` at ``P`` is lit by light ``i`` as the
sphere's normal ``R_i n`` is (same angle to the light), so, with ``k_i = |l_i - Q|^2 /
|l_i - P|^2`` (positions of light and points)::

    S_i = rho * k_i * L_i(R_i n) ~ rho * k_i * (L_i(n) + omega_i . (n x grad L_i(n)))

for the small rotation vector ``omega_i``. Given ``P`` (the pixel's ray times a depth)
and a current normal ``n`` (a table entry), the observation is brought back to the
sphere's geometry: ``S'_i = S_i / k_i - rho * omega_i . (n x grad L_i(n))``, and the
affine step of that entry refines the normal. The first round is at the entry whose
signature is nearest the falloff-corrected observation, each of the ``n_iter - 1``
later ones at the entry nearest the current normal. One round is the default: on the
synthetic booth's walkers (true depth) it gave 2.13 deg mean error, two rounds 2.11,
the far-light look-up 3.34. The view direction is left alone (the sphere's calibration
holds the view dependence of its own points; moving the view vector as well made a
worse fit in trials on the synthetic booth).

Axis convention: camera at the origin looking along -z; x to the image's right, y up,
z toward the camera; the row index grows downward, so y = -row. Lengths in metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from _checks import check_array


@dataclass(frozen=True, eq=False)
class NearLights:
    """Point-light geometry for the near-light correction of :func:`ebps_normals`.

    Parameters
    ----------
    positions : ndarray of shape (n_lights, 3)
        Light positions in metres, camera axes, in the calibration's light order.
    sphere_centre : ndarray of shape (3,)
        Centre of the reference sphere when it was calibrated (metres, camera axes).
    sphere_radius : float
        Its radius in metres.
    focal : float
        Focal length in pixels.
    principal_point : tuple of float
        ``(column, row)`` of the optical axis *in the frames given to*
        :func:`ebps_normals` (subtract a crop's origin).
    n_iter : int
        Correction rounds (each at the entry nearest the current normal).
    """

    positions: np.ndarray
    sphere_centre: np.ndarray
    sphere_radius: float
    focal: float
    principal_point: tuple
    n_iter: int = 1

    def __post_init__(self):
        pos = check_array("positions", self.positions, ndim=2, shape=(None, 3), finite=True)
        object.__setattr__(self, "positions", pos.astype(np.float64))
        centre = check_array("sphere_centre", self.sphere_centre, shape=(3,), finite=True)
        object.__setattr__(self, "sphere_centre", centre.astype(np.float64))
        if not float(self.sphere_radius) > 0:
            raise ValueError(f"sphere_radius must be positive (metres); got {self.sphere_radius}")
        object.__setattr__(self, "sphere_radius", float(self.sphere_radius))
        if not float(self.focal) > 0:
            raise ValueError(f"focal must be positive (pixels); got {self.focal}")
        object.__setattr__(self, "focal", float(self.focal))
        pp = tuple(float(v) for v in self.principal_point)
        if len(pp) != 2:
            raise ValueError(f"principal_point must be (column, row); got {self.principal_point}")
        object.__setattr__(self, "principal_point", pp)
        if isinstance(self.n_iter, bool) or not isinstance(self.n_iter, int) or self.n_iter < 1:
            raise ValueError(f"n_iter must be an integer >= 1; got {self.n_iter!r}")

    @classmethod
    def from_calibration(
        cls,
        calibration,
        positions,
        *,
        sphere_radius_m: float,
        focal: float,
        principal_point,
        frames_origin=(0, 0),
        n_iter: int = 1,
    ) -> NearLights:
        """Place the calibration's sphere in 3-D from its outline and physical radius.

        A sphere of radius ``R`` whose outline has radius ``r`` pixels is at distance
        ``R sqrt(1 + (focal / r)^2)`` from the camera, along the ray through the
        outline's centre.

        Parameters
        ----------
        calibration : Calibration
            With ``sphere["center"]`` (column, row) and ``sphere["radius"]`` (pixels).
        positions : ndarray of shape (n_lights, 3)
        sphere_radius_m : float
        focal : float
        principal_point : tuple of float
            ``(column, row)`` of the optical axis in the full camera image (that of the
            sphere's frames).
        frames_origin : tuple of int
            ``(column, row)`` of the frames' top-left pixel in the camera image (a crop).
        """
        sphere = getattr(calibration, "sphere", {}) or {}
        if "center" not in sphere or "radius" not in sphere:
            raise ValueError("calibration.sphere must hold the outline's center and radius")
        cx, cy = (float(v) for v in sphere["center"])
        r_px = float(sphere["radius"])
        px, py = (float(v) for v in principal_point)
        ray = np.array([(cx - px) / focal, -(cy - py) / focal, -1.0])
        dist = float(sphere_radius_m) * np.sqrt(1.0 + (float(focal) / r_px) ** 2)
        centre = ray / np.linalg.norm(ray) * dist
        ox, oy = (float(v) for v in frames_origin)
        return cls(
            positions=positions,
            sphere_centre=centre,
            sphere_radius=sphere_radius_m,
            focal=focal,
            principal_point=(px - ox, py - oy),
            n_iter=n_iter,
        )

    def kernel_params(self, depth) -> dict:
        return {
            "positions": self.positions,
            "sphere_centre": self.sphere_centre,
            "sphere_radius": self.sphere_radius,
            "focal": self.focal,
            "principal_point": self.principal_point,
            "depth": depth,
            "n_iter": self.n_iter,
        }


def check_depth(depth, shape, region) -> np.ndarray:
    """A depth (metres along the optical axis, positive) as a (1, 1) or (H, W) float64 array."""
    arr = np.asarray(depth, dtype=np.float64)
    if arr.ndim == 0:
        if not (np.isfinite(arr) and arr > 0):
            raise ValueError(f"depth must be a positive distance in metres; got {float(arr)}")
        return arr.reshape(1, 1)
    if arr.shape != tuple(shape):
        raise ValueError(f"depth must be a number or have shape {tuple(shape)}; got {arr.shape}")
    bad = region & ~(np.isfinite(arr) & (arr > 0))
    if bad.any():
        raise ValueError(
            f"depth must be finite and positive inside the mask; {int(bad.sum())} pixels are not"
        )
    return np.ascontiguousarray(arr)


def near_light_numpy(table, intensities, cols, rows, depth, near: NearLights):
    """Numpy reference of the kernel's near-light path (brute-force nearest entries).

    Parameters
    ----------
    table : SignatureTable
    intensities : ndarray of shape (P, m)
    cols, rows : ndarray of shape (P,)
        Pixel positions in the frames.
    depth : ndarray of shape (P,)
        Metres along the optical axis.

    Returns
    -------
    normals : ndarray of shape (P, 3)
    albedo, residual : ndarray of shape (P,)
    """
    s = np.asarray(intensities, dtype=np.float64)
    f = near.focal
    cx, cy = near.principal_point
    z = np.asarray(depth, dtype=np.float64)
    point = np.column_stack([(cols - cx) / f * z, -(rows - cy) / f * z, -z])
    to_light = near.positions[None, :, :] - point[:, None, :]  # (P, m, 3)
    rp2 = np.sum(to_light**2, axis=2)
    lhat = to_light / np.sqrt(rp2)[..., None]
    front = near.sphere_centre + np.array([0.0, 0.0, near.sphere_radius])
    s0 = s * rp2 / np.sum((near.positions - front) ** 2, axis=1)[None, :]
    index = table._brute_index(s0 / np.linalg.norm(s0, axis=1, keepdims=True))
    torque = table._torque()
    n = albedo = residual = None
    for round_i in range(near.n_iter):
        if round_i > 0:
            index = np.argmax(n @ table.normals.T, axis=1)
        nk = table.normals[index]
        q = near.sphere_centre + near.sphere_radius * nk  # (P, 3)
        to_q = near.positions[None, :, :] - q[:, None, :]
        o2 = np.sum(to_q**2, axis=2)
        ohat = to_q / np.sqrt(o2)[..., None]
        w = np.cross(lhat, ohat)
        sn = np.linalg.norm(w, axis=2)
        angle = np.arctan2(sn, np.sum(lhat * ohat, axis=2))
        omega = w * np.where(sn > 1e-15, angle / np.maximum(sn, 1e-300), 1.0)[..., None]
        rot = np.einsum("pmk,pmk->pm", omega, torque[index])
        sf = s * rp2 / o2
        a = table.norms[index, None] * table.signatures[index] + rot
        rho = np.linalg.norm(sf, axis=1) / np.linalg.norm(a, axis=1)
        corrected = sf - rho[:, None] * rot
        n, albedo, residual = table._affine_numpy(corrected, index)
    return n, albedo, residual
