"""The 2010 PHOTOFACE booth's Lambertian pipeline, frames to height: the baseline the booth's
own pipeline is measured against (``facebooth bench pipeline``).

Ambient subtraction, the face crop, PHOTOFACE analytic normals (4-light least squares with
the 3-light shadow check; the rig's light directions and inverse-square intensities at
the nominal subject position), Frankot-Chellappa over the crop's pixels whose normal
faces the camera, and the scale of the nominal subject distance.
"""

from __future__ import annotations

import time

import numpy as np

from capture import apply_crop, crop_face, subtract_ambient
from reconstruct._baselines import photoface_normals
from reconstruct._integrate import frankot_chellappa


def photoface2010(frameset, rig, *, crop_detector="auto", crop_pad=0.25):
    """The 2010 booth's Lambertian pipeline on one frame set.

    Parameters
    ----------
    frameset : capture.FrameSet
        The lit frames and the dark (ambient) frame.
    rig : capture.Rig
        Light positions, directions and intensities, the nominal subject distance and
        the pixel size there.
    crop_detector, crop_pad
        As :func:`capture.crop_face`.

    Returns
    -------
    height_mm : ndarray of shape (h, w)
        On the crop's grid; NaN where no height.
    mask : ndarray of shape (h, w), bool
        The pixels integrated.
    crop : capture.Crop
    timings : dict
        Seconds of ``ambient``, ``crop``, ``normals``, ``integrate``.
    """
    timings = {}
    t0 = time.perf_counter()
    ambient_free, _ = subtract_ambient(frameset)
    timings["ambient"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    crop = crop_face(ambient_free, detector=crop_detector, pad=crop_pad)
    frames = apply_crop(ambient_free, crop).frames
    timings["crop"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    point = np.array([0.0, 0.0, -rig.subject_distance_m])
    lights = rig.light_directions_at(point)
    inten = rig.light_intensities / np.sum((rig.light_positions - point) ** 2, axis=1)
    normals, _, _ = photoface_normals(frames, lights, inten / inten.mean())
    timings["normals"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mask = np.all(np.isfinite(normals), axis=2) & (np.nan_to_num(normals[..., 2]) > 0)
    height_px = frankot_chellappa(normals, mask)
    timings["integrate"] = time.perf_counter() - t0
    return height_px * rig.mm_per_pixel(), mask, crop, timings
