"""Accuracy of reconstructions against ground truth: angular and height errors.

The one place where the project measures normals and heights against a reference, so
that benchmarks and evaluations report the same figures in the same way.

Normals are compared by the angle between them. Heights are only known up to the
ambiguity of integration, which is removed before comparing:

- orthographic height maps leave the offset free (``remove="offset"``): the mean
  difference to the truth is subtracted (per 4-connected component with
  ``per_component=True``, since each component is integrated independently);
- perspective depth maps leave the scale free (``remove="scale"``): the estimate is
  multiplied by the median ratio truth / estimate, as bilateral normal integration
  (Cao et al. 2022) evaluates DiLiGenT depths.

Axis convention everywhere: x to the image's right, y up, z toward the camera; the row
index grows downward, so y = -row.
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage

from _checks import check_array, check_mask, check_option, check_same_shape

ANGLE_THRESHOLDS_DEG = (5.0, 10.0, 20.0)
HEIGHT_AMBIGUITIES = ("offset", "scale", "none")


def angular_error(estimate, truth) -> np.ndarray:
    """Angle in degrees between two fields of vectors, NaN where either is undefined.

    Parameters
    ----------
    estimate, truth : ndarray of shape (..., 3)
        Normals (for example (H, W, 3) maps or (N, 3) lists); they need not be unit
        length. NaN marks a missing vector.

    Returns
    -------
    ndarray of shape (...)
        ``atan2(|a x b|, a . b)`` in degrees (accurate at small and large angles alike);
        NaN where either vector has a NaN or zero length.
    """
    a = check_array("estimate", estimate, dtype=np.float64)
    b = check_array("truth", truth, dtype=np.float64)
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"estimate must have shape (..., 3); got {a.shape}")
    if b.shape != a.shape:
        raise ValueError(f"truth must have the same shape as estimate {a.shape}; got {b.shape}")
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    angle = np.degrees(np.arctan2(cross, dot))
    zero = (np.linalg.norm(a, axis=-1) == 0) | (np.linalg.norm(b, axis=-1) == 0)
    angle[zero] = np.nan
    return angle


def angular_error_stats(estimate, truth, mask=None, *, thresholds=ANGLE_THRESHOLDS_DEG) -> dict:
    """Summary of the angular error of a normal map over a region.

    Parameters
    ----------
    estimate, truth : ndarray of shape (H, W, 3)
        Normal maps (x right, y up, z toward the camera), NaN where undefined.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to evaluate (default all); of these, those where either map is NaN are
        left out and counted in ``missing``.
    thresholds : sequence of float
        Angles (degrees) for the shares of pixels below them.

    Returns
    -------
    dict
        ``pixels`` (evaluated), ``missing`` (in the mask but without both normals),
        ``mean_deg``, ``median_deg``, ``rms_deg``, ``p95_deg`` and ``under_deg``: for
        each threshold (as a string such as ``"5"``), the share of evaluated pixels
        whose error is below it. Figures are NaN when no pixel is evaluated.
    """
    err = angular_error(estimate, truth)
    region = check_mask("mask", mask, err.shape)
    ths = [float(t) for t in thresholds]
    if any(not np.isfinite(t) or t <= 0 for t in ths):
        raise ValueError(f"thresholds must be positive angles in degrees; got {list(thresholds)}")
    values = err[region & np.isfinite(err)]
    out = {"pixels": int(values.size), "missing": int(region.sum() - values.size)}
    if values.size == 0:
        nan = float("nan")
        out.update(mean_deg=nan, median_deg=nan, rms_deg=nan, p95_deg=nan)
        out["under_deg"] = {_key(t): nan for t in ths}
        return out
    out.update(
        mean_deg=float(values.mean()),
        median_deg=float(np.median(values)),
        rms_deg=float(np.sqrt(np.mean(values**2))),
        p95_deg=float(np.percentile(values, 95)),
    )
    out["under_deg"] = {_key(t): float(np.mean(values < t)) for t in ths}
    return out


def _key(t: float) -> str:
    return f"{t:g}"


def _height_inputs(height, truth, mask):
    h = check_array("height", height, ndim=2, dtype=np.float64)
    t = check_array("truth", truth, ndim=2, dtype=np.float64)
    check_same_shape(height=h, truth=t)
    region = check_mask("mask", mask, h.shape)
    return h, t, region & np.isfinite(h) & np.isfinite(t)


def align_height(height, truth, mask=None, *, remove="offset", per_component=False):
    """Remove the integration ambiguity of ``height`` against ``truth``.

    Parameters
    ----------
    height : ndarray of shape (H, W)
        Estimated height (orthographic) or depth (perspective); NaN for no value.
    truth : ndarray of shape (H, W)
        Reference in the same units; NaN for no value.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to compare (default all); only those where both maps have a value are
        used.
    remove : {"offset", "scale", "none"}
        ``"offset"``: add the mean of ``truth - height`` (least-squares offset).
        ``"scale"``: multiply by the median of ``truth / height`` (perspective depth,
        known up to scale). ``"none"``: compare as given.
    per_component : bool
        Fit one offset (or scale) per 4-connected component of the compared pixels, as
        each component of a mask is integrated independently.

    Returns
    -------
    aligned : ndarray of shape (H, W)
        The aligned estimate on the compared pixels, NaN elsewhere.
    compared : ndarray of shape (H, W), bool
        The compared pixels (mask, and both maps finite).
    """
    check_option("remove", remove, HEIGHT_AMBIGUITIES)
    h, t, ok = _height_inputs(height, truth, mask)
    aligned = np.full(h.shape, np.nan)
    if not ok.any():
        return aligned, ok
    if per_component:
        labels, n = scipy.ndimage.label(ok)
        lab = labels[ok] - 1
    else:
        n = 1
        lab = np.zeros(int(ok.sum()), dtype=np.intp)
    hv, tv = h[ok], t[ok]
    if remove == "offset":
        offset = np.bincount(lab, tv - hv, minlength=n) / np.bincount(lab, minlength=n)
        aligned[ok] = hv + offset[lab]
    elif remove == "scale":
        if np.any(hv == 0):
            raise ValueError("height must be non-zero where compared to remove a scale (a depth)")
        ratio = tv / hv
        scale = np.array([np.median(ratio[lab == k]) for k in range(n)])
        aligned[ok] = hv * scale[lab]
    else:
        aligned[ok] = hv
    return aligned, ok


def height_error_map(height, truth, mask=None, *, remove="offset", per_component=False):
    """Signed error ``aligned - truth`` per pixel (see :func:`align_height`).

    Returns
    -------
    ndarray of shape (H, W)
        In the units of ``truth``; NaN outside the compared pixels.
    """
    aligned, _ = align_height(height, truth, mask, remove=remove, per_component=per_component)
    return aligned - np.asarray(truth, dtype=np.float64)


def height_error_stats(height, truth, mask=None, *, remove="offset", per_component=False) -> dict:
    """Summary of the height error after removing the ambiguity (see :func:`align_height`).

    Returns
    -------
    dict
        ``pixels`` (compared), ``remove``, ``per_component``, ``rmse``, ``mean_abs``,
        ``median_abs``, ``p95_abs`` and ``max_abs`` in the units of ``truth``; NaN when
        no pixel is compared.
    """
    err = height_error_map(height, truth, mask, remove=remove, per_component=per_component)
    values = np.abs(err[np.isfinite(err)])
    out = {"pixels": int(values.size), "remove": remove, "per_component": bool(per_component)}
    if values.size == 0:
        nan = float("nan")
        out.update(rmse=nan, mean_abs=nan, median_abs=nan, p95_abs=nan, max_abs=nan)
        return out
    out.update(
        rmse=float(np.sqrt(np.mean(values**2))),
        mean_abs=float(values.mean()),
        median_abs=float(np.median(values)),
        p95_abs=float(np.percentile(values, 95)),
        max_abs=float(values.max()),
    )
    return out
