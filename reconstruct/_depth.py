"""The subject's distance from the booth's own light: the depth that best explains the shading.

With near point lights, the ratios between the frames of a pixel depend on where the
surface point is: each light's irradiance falls off with the square of its distance and
its direction turns as the point moves. :func:`ebps_normals` with :class:`NearLights`
undoes both for an assumed depth; at the wrong depth the corrected signatures leave the
signature surface of the reference sphere and the look-up's match residual grows. The
median residual over the face, as a function of the assumed distance, therefore has its
minimum near the face's true distance. A coarse log-spaced scan brackets the minimum, a
finer scan narrows it and a parabola through the three best points places it.

On the synthetic booth (20 walkers, session 1, motion on) the distance found this way gave
EBPS normals of 2.13 deg mean error, against 2.09 deg at the true median depth of the face
and 2.92 deg at the distance implied by the face's width (whose error has a spread of
about 7 %): it is the better estimate, and it needs no assumption about head sizes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from _checks import check_array, check_mask, check_option
from reconstruct._ebps import Calibration, default_dark_threshold, ebps_normals
from reconstruct._signature import IMPLEMENTATIONS

__all__ = ["DistanceEstimate", "estimate_distance"]


@dataclass(frozen=True)
class DistanceEstimate:
    """Result of :func:`estimate_distance`.

    Attributes
    ----------
    distance_m : float
        Distance of the face's surface along the optical axis, metres.
    at_bound : bool
        The minimum lies at an end of the searched range (the estimate is that end).
    pixels : int
        Pixels the residual was measured on.
    candidates_m, median_residual : ndarray of shape (k,)
        Every distance tried (coarse and fine scans, ascending) and its median residual.
    """

    distance_m: float
    at_bound: bool
    pixels: int
    candidates_m: np.ndarray = field(repr=False)
    median_residual: np.ndarray = field(repr=False)


def _median_residual(frames, calibration, near_lights, sample, dark, distances, implementation):
    """Median look-up residual over ``sample`` at each distance: (len(distances),)."""
    if implementation == "numba":
        # one compiled call for all the distances (the look-ups of ebps_normals's kernel)
        near = near_lights.kernel_params(None)
        if frames.dtype not in (np.float32, np.float64):
            frames = frames.astype(np.float64)
        return calibration.table.median_residuals(
            frames,
            np.ascontiguousarray(sample),
            distances,
            dark=dark,
            min_lit=3,
            near=near,
            rounds=near_lights.n_iter,
        )
    out = []
    for d in distances:
        res = ebps_normals(
            frames,
            calibration,
            mask=sample,
            dark_threshold=dark,
            method="brute",
            implementation="numpy",
            near_lights=near_lights,
            depth=d,
        )
        r = res.residual[sample]
        r = r[np.isfinite(r)]
        out.append(float(np.median(r)) if r.size else np.inf)
    return np.asarray(out)


def _subsampled(frames, near_lights, region, stride):
    """Every ``stride``-th pixel of ``region``'s bounding box, as frames of their own.

    A subsampled grid is the image of a camera with focal ``f / stride`` whose principal
    point moves with the box's corner, so the near-light geometry stays exact.
    """
    rows = np.flatnonzero(region.any(axis=1))
    cols = np.flatnonzero(region.any(axis=0))
    if rows.size == 0:
        return frames[:, :0, :0], near_lights, region[:0, :0]
    r0, c0 = int(rows[0]), int(cols[0])
    box = (slice(r0, int(rows[-1]) + 1, stride), slice(c0, int(cols[-1]) + 1, stride))
    ppx, ppy = near_lights.principal_point
    lights = replace(
        near_lights,
        focal=near_lights.focal / stride,
        principal_point=((ppx - c0) / stride, (ppy - r0) / stride),
    )
    return np.ascontiguousarray(frames[(slice(None), *box)]), lights, region[box]


def _checked_inputs(frames, calibration, near_lights, mask, initial_m, log_span, implementation):
    """Checked arguments of :func:`estimate_distance` but the counts: ``(frames, mask, lo, hi)``."""
    if not isinstance(calibration, Calibration):
        raise ValueError(f"calibration must be a Calibration; got {type(calibration).__name__}")
    check_option("implementation", implementation, IMPLEMENTATIONS)
    arr = check_array("frames", frames, ndim=3)
    calibration.check_compatible(n_lights=arr.shape[0])
    if near_lights.positions.shape[0] != arr.shape[0]:
        raise ValueError(
            f"near_lights must place {arr.shape[0]} lights; got {near_lights.positions.shape[0]}"
        )
    region = check_mask("mask", mask, arr.shape[1:])
    if not np.isfinite(initial_m) or initial_m <= 0:
        raise ValueError(f"initial_m must be a positive distance in metres; got {initial_m!r}")
    lo, hi = (float(v) for v in log_span)
    if not lo < 0.0 < hi:
        raise ValueError(f"log_span must be (negative, positive); got {log_span!r}")
    return arr, region, lo, hi


def _check_counts(**counts):
    """Each ``name=(value, least)`` must be an integer >= least."""
    for name, (value, least) in counts.items():
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
            raise ValueError(f"{name} must be an integer >= {least}; got {value!r}")


def _coarse_to_fine(residuals, lo, hi, n_coarse, n_fine):
    """Scan ``[lo, hi]``, then the two intervals around the minimum; ascending ``(logs, resid)``.

    ``residuals`` maps an array of log-ratios to their median residuals.
    """
    coarse = np.linspace(lo, hi, n_coarse)
    r_coarse = residuals(coarse)
    i = int(np.argmin(r_coarse))
    fine = np.linspace(coarse[max(i - 1, 0)], coarse[min(i + 1, n_coarse - 1)], n_fine)
    # the scan's points again (the middle one only up to rounding) are not tried twice
    fine = fine[np.min(np.abs(fine[:, None] - coarse[None, :]), axis=1) > 1e-9]
    r_fine = residuals(fine)
    logs = np.concatenate([coarse, fine])
    resid = np.concatenate([r_coarse, r_fine])
    order = np.argsort(logs)
    return logs[order], resid[order]


def _parabola_minimum(logs, resid):
    """The least residual's log-ratio, refined by a parabola; ``(best, at_bound)``."""
    j = int(np.argmin(resid))
    best = logs[j]
    at_bound = bool(j == 0 or j == logs.size - 1)
    if not at_bound:
        # vertex of the parabola through the minimum and its two neighbours
        x = logs[j - 1 : j + 2]
        y = resid[j - 1 : j + 2]
        denom = (x[0] - x[1]) * (x[0] - x[2]) * (x[1] - x[2])
        a = (x[2] * (y[1] - y[0]) + x[1] * (y[0] - y[2]) + x[0] * (y[2] - y[1])) / denom
        b = (
            x[2] ** 2 * (y[0] - y[1]) + x[1] ** 2 * (y[2] - y[0]) + x[0] ** 2 * (y[1] - y[2])
        ) / denom
        if a > 0:
            best = float(np.clip(-b / (2 * a), x[0], x[2]))
    return best, at_bound


def estimate_distance(
    frames,
    calibration,
    near_lights,
    mask,
    initial_m: float,
    *,
    log_span: tuple[float, float] = (-0.35, 0.25),
    n_coarse: int = 13,
    n_fine: int = 5,
    stride: int = 3,
    min_pixels: int = 100,
    rounds: int = 2,
    dark_threshold: float | None = None,
    implementation: str = "numba",
) -> DistanceEstimate:
    """Distance of a face from the near lights' falloff: the minimum of the look-up residual.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Ambient-free frames, lights in the calibration's order.
    calibration : Calibration
    near_lights : NearLights
        The lights' positions and the reference sphere's place (principal point in the
        coordinates of ``frames``).
    mask : ndarray of shape (H, W) of bool
        The face's reliable pixels (e.g. the weight mask of a first, far-light look-up).
    initial_m : float
        A first guess in metres (e.g. from the face's width); the search covers
        ``initial_m * exp(log_span)``.
    log_span : (float, float)
        Searched range, as natural logarithms of the ratio to ``initial_m`` (default
        about -30 % to +28 %).
    n_coarse, n_fine : int
        Distances of the coarse scan over the range and of the fine scan over the two
        coarse intervals around its minimum.
    stride : int
        Measure on every ``stride``-th row and column of ``mask`` (the residual's median
        needs a few thousand pixels, not all of them).
    min_pixels : int
        Fewer sampled pixels than this is an error.
    rounds : int
        Near-light correction rounds of the scan's look-ups. The normals need one, but
        the residual of a wrong depth is only fully revealed after the second (with one,
        a curved surface's estimate drifted by up to 4.5 % in the tests).
    dark_threshold : float, optional
        That of the look-ups (default: :func:`reconstruct.default_dark_threshold` of
        ``frames``, as the whole frames' look-up would use).
    implementation : {"numba", "numpy"}
        The compiled look-up (every distance in one call), or the reference (brute-force
        nearest entries, numpy refinement; slow).

    Returns
    -------
    DistanceEstimate
    """
    arr, region, lo, hi = _checked_inputs(
        frames, calibration, near_lights, mask, initial_m, log_span, implementation
    )
    _check_counts(
        n_coarse=(n_coarse, 3), n_fine=(n_fine, 3), stride=(stride, 1), rounds=(rounds, 1)
    )
    small, lights, sample = _subsampled(arr, replace(near_lights, n_iter=rounds), region, stride)
    n_sample = int(sample.sum())
    if n_sample < min_pixels:
        raise ValueError(
            f"mask must hold at least {min_pixels} sampled pixels (stride {stride}); got {n_sample}"
        )
    # the whole frames' threshold, as the full look-up would use
    dark = default_dark_threshold(arr) if dark_threshold is None else float(dark_threshold)

    def residuals(logs):
        distances = initial_m * np.exp(logs)
        return _median_residual(small, calibration, lights, sample, dark, distances, implementation)

    logs, resid = _coarse_to_fine(residuals, lo, hi, n_coarse, n_fine)
    best, at_bound = _parabola_minimum(logs, resid)
    return DistanceEstimate(
        distance_m=float(initial_m * np.exp(best)),
        at_bound=at_bound,
        pixels=n_sample,
        candidates_m=initial_m * np.exp(logs),
        median_residual=resid,
    )
