"""The pose of a face in one ordinary photo, fitted to a candidate's 3-D surface and cone.

The candidate's canonical surface points (u, v, w in mm: x right, y up, z out of the
face, origin at the nose tip) are projected into the photo under a pose (image position
of the nose tip, scale, yaw, pitch, roll; orthographic camera at the face's scale), the
photo is sampled there, and the pose is the one that minimises the sampled photo's
distance to the candidate's cone subspace: a coarse search over position and scale,
then bounded non-linear least squares on the projection residual
(:func:`scipy.optimize.least_squares`, trust-region reflective). Because the pose is
fitted to the candidate's own face, pose and lighting are removed together.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from _checks import check_array

# Where the nose tip sits in a Haar face box (fraction of the box height below its centre)
# and the box width in mm: measured on synthetic walkers; only the starting point of the
# pose search, which then moves by up to SEARCH_PX.
NOSE_BELOW_CENTRE = 0.11
HAAR_BOX_MM = 144.0
SEARCH_PX = 36.0
# Forward-difference steps of the pose's Jacobian (column, row in px; log scale; angles
# in radians): the photo is sampled by bilinear interpolation at 1/32 px, so a step
# must move the points by a sizeable part of a pixel for the difference to see the slope.
_JACOBIAN_STEPS = np.array([0.5, 0.5, 0.005, 0.005, 0.005, 0.005])


def project_points(points_mm, pose) -> tuple[np.ndarray, np.ndarray]:
    """Image (column, row) of canonical points under a pose.

    Parameters
    ----------
    points_mm : ndarray of shape (P, 3)
        Canonical (u, v, w) in mm.
    pose : array_like of shape (6,)
        ``(column, row, log px_per_mm, yaw, pitch, roll)``: the nose tip's pixel, the
        scale, and the rotation ``Rz(roll) Ry(yaw) Rx(pitch)`` (radians) from canonical to
        camera axes (x right, y up, z toward the camera; row = -y).

    Returns
    -------
    cols, rows : ndarray of shape (P,)
    """
    c, r, logk, yaw, pitch, roll = np.asarray(pose, dtype=np.float64)
    rotation = Rotation.from_euler("ZYX", [roll, yaw, pitch]).as_matrix()
    cam = np.asarray(points_mm, dtype=np.float64) @ rotation.T
    k = np.exp(logk)
    return c + k * cam[:, 0], r - k * cam[:, 1]


def _sample(image, cols, rows) -> np.ndarray:
    out = cv2.remap(
        image,
        cols.astype(np.float32).reshape(1, -1),
        rows.astype(np.float32).reshape(1, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    return out.reshape(cols.shape).astype(np.float64)


def prepare_photo(image, spacing_mm: float, px_per_mm: float) -> np.ndarray:
    """The photo as float32, smoothed to the grid's spacing (no aliasing when sampled).

    Parameters
    ----------
    image : ndarray of shape (H, W)
    spacing_mm : float
        Spacing of the canonical grid the photo will be sampled on.
    px_per_mm : float
        The photo's scale at the face.
    """
    img = check_array("image", image, ndim=2, finite=True).astype(np.float32)
    sigma = 0.4 * spacing_mm * px_per_mm
    if sigma > 0.5:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    return img


@dataclass(frozen=True)
class PhotoFit:
    """A photo fitted onto one candidate's grid.

    Attributes
    ----------
    grid_image : ndarray of shape (G, G)
        The photo sampled at the candidate's surface points; NaN outside its mask.
    pose : ndarray of shape (6,)
        ``(column, row, log px_per_mm, yaw, pitch, roll)`` (see :func:`project_points`).
    subspace_distance : float
        Relative distance to the candidate's k-D subspace at that pose, in [0, 1].
    extra : dict
        ``evaluations``: residual evaluations of the fit.
    """

    grid_image: np.ndarray
    pose: np.ndarray
    subspace_distance: float
    extra: dict = field(default_factory=dict)


def initial_pose(crop, *, px_per_mm=None) -> np.ndarray:
    """A starting pose from a face box: the nose tip below the box centre, frontal.

    Parameters
    ----------
    crop : capture.Crop
        Its ``raw_box`` ``(x, y, w, h)`` is the detector's face box.
    px_per_mm : float, optional
        Default: the box width over :data:`HAAR_BOX_MM`.

    Returns
    -------
    ndarray of shape (6,)
    """
    x, y, w, h = crop.raw_box
    k = float(px_per_mm) if px_per_mm is not None else w / HAAR_BOX_MM
    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"px_per_mm must be a positive number; got {px_per_mm!r}")
    return np.array([x + w / 2, y + h / 2 + NOSE_BELOW_CENTRE * h, np.log(k), 0.0, 0.0, 0.0])


def photo_to_grid(
    photo, cone, points_mm, start, *, search_px=SEARCH_PX, max_angle_deg=25.0
) -> PhotoFit:
    """Bring a prepared photo onto a candidate's grid by the pose nearest its cone.

    Parameters
    ----------
    photo : ndarray of shape (H, W)
        From :func:`prepare_photo`.
    cone : ConeTemplate
        The candidate's cone (its ``basis`` on the ``mask``'s P pixels).
    points_mm : ndarray of shape (P, 3)
        Canonical (u, v, w) of the mask's pixels, row-major.
    start : ndarray of shape (6,)
        Starting pose (:func:`initial_pose`).
    search_px : float
        How far (pixels) the nose tip may move from the start.
    max_angle_deg : float
        Bound on yaw, pitch and roll.

    Returns
    -------
    PhotoFit
    """
    search_px = float(search_px)
    start = np.asarray(start, dtype=np.float64)
    pts = np.asarray(points_mm, dtype=np.float64)
    basis = cone.basis.astype(np.float64)

    def residual(pose):
        x = _sample(photo, *project_points(pts, pose))
        n = np.linalg.norm(x)
        if n == 0:
            return np.ones_like(x) / np.sqrt(x.size)
        x = x / n
        return x - basis @ (basis.T @ x)

    a = np.deg2rad(max_angle_deg)
    lo = np.array([start[0] - search_px, start[1] - search_px, start[2] - 0.2, -a, -a, -a])
    hi = np.array([start[0] + search_px, start[1] + search_px, start[2] + 0.2, a, a, a])
    x0 = np.clip(_coarse_pose(residual, start, search_px), lo, hi)
    cached = _LastResidual(residual)
    fit = least_squares(
        cached,
        x0,
        jac=cached.jacobian,
        bounds=(lo, hi),
        method="trf",
        x_scale="jac",
        ftol=1e-4,
        xtol=1e-6,
        gtol=1e-8,
        max_nfev=100,
    )
    pose = fit.x
    values = _sample(photo, *project_points(pts, pose))
    grid = np.full(cone.mask.shape, np.nan)
    grid[cone.mask] = values
    evaluations = int(fit.nfev + fit.njev * pose.size)
    return PhotoFit(grid, pose, float(np.linalg.norm(fit.fun)), {"evaluations": evaluations})


def _coarse_pose(residual, start, search_px) -> np.ndarray:
    """The best frontal pose on a grid of nose-tip positions and three scales."""
    offsets = np.arange(-3, 4) * (search_px / 4.0)
    best = (np.inf, start)
    for dlog in (-0.08, 0.0, 0.08):
        for dr in offsets:
            for dc in offsets:
                pose = start + np.array([dc, dr, dlog, 0.0, 0.0, 0.0])
                d = float(np.sum(residual(pose) ** 2))
                if d < best[0]:
                    best = (d, pose)
    return best[1]


class _LastResidual:
    """The residual, remembering its last value for the forward-difference Jacobian there
    (least_squares asks for the Jacobian at the point it has just evaluated)."""

    def __init__(self, residual):
        self._residual = residual
        self._x = None
        self._r = None

    def __call__(self, x):
        self._x, self._r = np.array(x, dtype=np.float64), self._residual(x)
        return self._r

    def jacobian(self, x):
        r = self._r if np.array_equal(x, self._x) else self(x)
        x = np.array(x, dtype=np.float64)
        J = np.empty((r.size, x.size))
        for i, step in enumerate(_JACOBIAN_STEPS):
            xi = x.copy()
            xi[i] += step
            J[:, i] = (self._residual(xi) - r) / step
        return J
