"""The result of reconstructing one capture: geometry, reliability and figures."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, eq=False)
class Reconstruction:
    """Normals, albedo, weights and height of one capture (on its cropped image grid).

    Attributes
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals (x right, y up, z toward the camera); NaN where undefined.
    albedo : ndarray of shape (H, W)
        NaN where undefined.
    residual : ndarray of shape (H, W)
        Look-up residual of the photometric model; NaN where undefined.
    weight : ndarray of shape (H, W)
        Reliability weight in [0, 1] (0 outside ``mask``).
    mask : ndarray of shape (H, W), bool
        The face region that was integrated.
    height : ndarray of shape (H, W)
        Height toward the camera in mm (mean zero over the mask); NaN outside ``mask``.
    mm_per_pixel : float
        Pixel size at the face used to scale the height.
    timings : dict of str to float
        Seconds per stage.
    quality : dict
        Quality figures (saturation, mask fraction, crop method, ...).
    """

    normals: np.ndarray
    albedo: np.ndarray
    residual: np.ndarray
    weight: np.ndarray
    mask: np.ndarray
    height: np.ndarray
    mm_per_pixel: float
    timings: dict = field(default_factory=dict)
    quality: dict = field(default_factory=dict)

    def __post_init__(self):
        n = np.asarray(self.normals)
        if n.ndim != 3 or n.shape[2] != 3:
            raise ValueError(f"normals must have shape (H, W, 3); got {n.shape}")
        shape = n.shape[:2]
        for name in ("albedo", "residual", "weight", "mask", "height"):
            a = np.asarray(getattr(self, name))
            if a.shape != shape:
                raise ValueError(
                    f"{name} must have the normals' image shape {shape}; got {a.shape}"
                )
        if not (np.isfinite(self.mm_per_pixel) and self.mm_per_pixel > 0):
            raise ValueError(f"mm_per_pixel must be positive; got {self.mm_per_pixel!r}")

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(np.asarray(self.normals).shape[:2])
