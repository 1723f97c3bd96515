"""Capture quality: is one reconstruction good enough to enrol?

Four figures of one capture, each with a limit, and one score:

- **coverage**: the share of the canonical face region (an ellipse around the nose tip
  on the aligned grid, from the brows to the chin and cheek to cheek) with values; an
  occluded or turned-away half of the face, or a face cut by the crop, lacks it;
- **mask fraction**: the share of the face box the pipeline trusted (its weight mask);
- **asymmetry**: the median angle between the aligned normals and their mirror images
  across the face's symmetry plane, in degrees, over the face region's cells that have
  values on both sides (a face is nearly mirror-symmetric; a reconstruction bent by
  motion or noise, or a mis-found symmetry plane, is not);
- **photometric residual**: the median look-up residual ``||s - t(n)||`` over the mask
  (the unit-signature distance between the pixel's frames and the nearest shading the
  calibration can produce: how well the photometric model explains the frames).

Each figure maps to ``[0, 1]``: 1 at or beyond the value of a typical good capture, 0 at
its limit, linearly between; the capture's score is the least of the four, so a score of
0 means that some figure is at or past its limit, and the score says how far the
weakest figure is from failing.

Pure array code: no files, no printing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from _checks import check_array, check_mask
from recognition._align import AlignedFace


@dataclass(frozen=True)
class QualityLimits:
    """The limits of :func:`capture_quality`, and the figures of a typical good capture.

    Measured on good synthetic walkers (booth seeds 10-14, 5 people x 2 moving passes,
    booth defaults; 50 captures) against degraded ones (seeds 10-11, 2 people x 2
    passes: a hand over one cheek from a quarter of the head's half-width off the
    midline, one flash at 70 % of its power, the forehead and eyes covered, a coarse
    dark mesh over 40 % of the face, a tenth and a twentieth of the exposure). Each
    limit is set by a principle, with the measured ranges beside it; the typical value
    (the good captures' median) anchors the score's 1. The figures come from
    ``docs/quality_gates/measure_capture.py``.

    Not every degraded capture is refused: five to eight times the walking motion is
    registered away (figures as good captures'), twelve to twenty times is refused by the
    pipeline itself, as are most captures at a twentieth of the exposure; a hand over
    one cheek of one person of three at an unseen seed passed (coverage 0.82, asymmetry
    3.7 deg).

    Attributes
    ----------
    min_coverage : float
        A capture lacking a fifth of the inner face region lacks whole features (a
        cheek, the brows, the chin): 0.80. Good 0.87-0.98 (median 0.965); a hand over
        one cheek 0.68-0.88, the forehead covered 0.74-0.91.
    typical_coverage : float
    min_mask_fraction : float
        A face fills about pi/4 of its box, and the box is the face padded by a quarter
        on each side, so a whole face covers about 0.35 of it; less than 0.15 is less
        than half a face. Good 0.26-0.40 (median 0.34); a dark mesh over 40 % of the
        face 0.10.
    typical_mask_fraction : float
    max_asymmetry_deg : float
        Twice the worst good capture, rounded: 7 deg. Good 1.8-3.7 deg (median 2.6); a
        hand over one cheek 9.0-20.2, one flash at 70 % 7.6-10.2, a twentieth of the
        exposure 4.2.
    typical_asymmetry_deg : float
    max_residual : float
        Four per cent of the signal unexplained by any shading the calibration can
        produce: 0.04, 1.7x the worst good capture (one person whose two passes gave
        0.023 and 0.024; the others at most 0.010). Good 0.0046-0.024 (median 0.0060);
        one flash at 70 % 0.059-0.068, a twentieth of the exposure 0.041 (a tenth:
        0.021-0.027, passed: no noisier than that good person's frames).
    typical_residual : float
    """

    min_coverage: float = 0.80
    typical_coverage: float = 0.965
    min_mask_fraction: float = 0.15
    typical_mask_fraction: float = 0.34
    max_asymmetry_deg: float = 7.0
    typical_asymmetry_deg: float = 2.6
    max_residual: float = 0.04
    typical_residual: float = 0.006


@dataclass(frozen=True)
class FaceRegion:
    """The canonical face region: an ellipse on the aligned grid, relative to the nose tip.

    Attributes
    ----------
    centre_mm : tuple of float
        ``(u, v)`` of the ellipse's centre, mm from the nose tip (v up).
    semi_axes_mm : tuple of float
        Horizontal and vertical semi-axes in mm.
    """

    # The inner face: 45 mm either side of the symmetry plane, from 50 mm above the nose
    # tip (the brows) to 60 mm below it (the chin), which every good synthetic capture
    # had values on (at least 87 % of it; the eyes are always masked). Wider ellipses
    # reach the temples and the jaw's flanks, which a turned head hides: at 55 x 60 mm
    # the good captures' least coverage fell to 0.79, as low as a hand over one cheek.
    centre_mm: tuple = (0.0, -5.0)
    semi_axes_mm: tuple = (45.0, 55.0)

    def cells(self, aligned: AlignedFace) -> np.ndarray:
        """The region's cells on ``aligned``'s grid, ``(G, G)`` bool."""
        g = aligned.mask.shape[0]
        u = aligned.origin_mm[0] + np.arange(g) * aligned.spacing_mm
        v = aligned.origin_mm[1] - np.arange(g) * aligned.spacing_mm
        uu, vv = np.meshgrid(u, v)
        a, b = (float(s) for s in self.semi_axes_mm)
        du, dv = uu - float(self.centre_mm[0]), vv - float(self.centre_mm[1])
        return (du / a) ** 2 + (dv / b) ** 2 <= 1.0


@dataclass(frozen=True)
class CaptureQuality:
    """The quality of one capture: figures, score and what failed.

    Attributes
    ----------
    coverage : float
        Share of the canonical face region with values, in [0, 1].
    mask_fraction : float
        Share of the face box inside the reconstruction's mask, in [0, 1].
    asymmetry_deg : float
        Median angle between the normals and their mirror images (NaN when no cell has
        values on both sides).
    residual : float
        Median photometric look-up residual over the mask (NaN for an empty mask).
    score : float
        In [0, 1]: the least of the four figures' scores (0 when one is at or past its
        limit).
    failed : tuple of str
        One reason per figure at or past its limit, worst first, e.g.
        ``"coverage 62% (at least 80%)"``; empty for a capture that passes.
    limits : QualityLimits
    """

    coverage: float
    mask_fraction: float
    asymmetry_deg: float
    residual: float
    score: float
    failed: tuple = ()
    limits: QualityLimits = field(default_factory=QualityLimits, repr=False)

    @property
    def passed(self) -> bool:
        return not self.failed

    def to_dict(self) -> dict:
        """Plain values: the four figures, ``score``, ``passed`` and ``failed``."""
        return {
            "coverage": float(self.coverage),
            "mask_fraction": float(self.mask_fraction),
            "asymmetry_deg": float(self.asymmetry_deg),
            "residual": float(self.residual),
            "score": float(self.score),
            "passed": self.passed,
            "failed": list(self.failed),
        }


def mirror_asymmetry_deg(aligned: AlignedFace, region=None) -> float:
    """Median angle (degrees) between the aligned normals and their mirror images.

    The mirror image of cell ``(i, j)`` at canonical ``u`` is the cell at ``-u`` (the
    symmetry plane is ``u = 0``); its normal ``(x, y, z)`` mirrors to ``(-x, y, z)``.

    Parameters
    ----------
    aligned : AlignedFace
        On a grid symmetric about ``u = 0`` (``align_face``'s default ``centre_mm`` has
        ``u = 0``).
    region : ndarray of shape (G, G) of bool, optional
        Cells to use (default all).

    Returns
    -------
    float
        NaN when no cell has values on both sides.
    """
    g = aligned.mask.shape[1]
    # mirror column of j: u0 + j' s = -(u0 + j s)  =>  j' = -2 u0 / s - j
    offset = -2.0 * aligned.origin_mm[0] / aligned.spacing_mm
    if abs(offset - round(offset)) > 1e-6:
        raise ValueError(
            "aligned must be on a grid symmetric about u = 0; its origin "
            f"{aligned.origin_mm[0]:.3f} mm is not a multiple of half its spacing"
        )
    cols = int(round(offset)) - np.arange(g)
    inside = (cols >= 0) & (cols < g)
    n = np.where(aligned.mask[..., None], np.asarray(aligned.normals, dtype=np.float64), np.nan)
    mirrored = np.full_like(n, np.nan)
    mirrored[:, inside] = n[:, cols[inside]] * np.array([-1.0, 1.0, 1.0])
    both = aligned.mask & np.all(np.isfinite(mirrored), axis=2)
    if region is not None:
        both &= check_mask("region", region, aligned.mask.shape)
    if not both.any():
        return float("nan")
    a, b = n[both], mirrored[both]
    cross = np.linalg.norm(np.cross(a, b), axis=1)
    dot = np.sum(a * b, axis=1)
    return float(np.median(np.degrees(np.arctan2(cross, dot))))


def capture_quality(
    aligned: AlignedFace,
    mask,
    residual,
    *,
    limits: QualityLimits | None = None,
    region: FaceRegion | None = None,
) -> CaptureQuality:
    """The quality of one capture from its reconstruction and its aligned face.

    Parameters
    ----------
    aligned : AlignedFace
        The reconstruction on the canonical grid (:func:`align_face`).
    mask : ndarray of shape (H, W) of bool
        The reconstruction's mask on its face box.
    residual : ndarray of shape (H, W)
        The photometric look-up residual on the face box (NaN where undefined).
    limits : QualityLimits, optional
    region : FaceRegion, optional
        The canonical face region (default :class:`FaceRegion`).

    Returns
    -------
    CaptureQuality
    """
    if not isinstance(aligned, AlignedFace):
        raise ValueError(f"aligned must be an AlignedFace; got {type(aligned).__name__}")
    lim = limits if limits is not None else QualityLimits()
    m = check_mask("mask", mask, np.shape(mask))
    res = check_array("residual", residual, ndim=2, shape=m.shape).astype(np.float64)
    cells = (region if region is not None else FaceRegion()).cells(aligned)
    coverage = float(np.mean(aligned.mask[cells])) if cells.any() else 0.0
    mask_fraction = float(m.mean())
    asym = mirror_asymmetry_deg(aligned, cells)
    used = m & np.isfinite(res)
    resid = float(np.median(res[used])) if used.any() else float("nan")
    figures = (
        # (score, margin past the limit (worst first), reason)
        _at_least("coverage", coverage, lim.min_coverage, lim.typical_coverage, percent=True),
        _at_least(
            "mask fraction",
            mask_fraction,
            lim.min_mask_fraction,
            lim.typical_mask_fraction,
            percent=True,
        ),
        _at_most("asymmetry", asym, lim.max_asymmetry_deg, lim.typical_asymmetry_deg, " deg"),
        _at_most("photometric residual", resid, lim.max_residual, lim.typical_residual, ""),
    )
    failed = tuple(r for _, past, r in sorted(figures, key=lambda f: -f[1]) if past > 0)
    score = float(min(s for s, _, _ in figures))
    return CaptureQuality(coverage, mask_fraction, asym, resid, score, failed, lim)


def _score(value, limit, typical):
    """0 at the limit, 1 at the typical value, linear between (NaN scores 0)."""
    if not np.isfinite(value):
        return 0.0
    return float(np.clip((value - limit) / (typical - limit), 0.0, 1.0))


# A figure that could not be measured fails, but is named after those that were measured
# past their limits: these say what went wrong (half the face missing leaves nothing to
# mirror).
_UNMEASURED = 1e-12


def _at_least(name, value, limit, typical, percent=False):
    """(score, how far past the limit as a fraction of it (0 when within), reason)."""
    fmt = (lambda x: f"{100 * x:.3g}%") if percent else (lambda x: f"{x:.3g}")
    if not np.isfinite(value):
        return 0.0, _UNMEASURED, f"{name} not measurable (at least {fmt(limit)} needed)"
    past = (limit - value) / limit if value < limit else 0.0
    return _score(value, limit, typical), past, f"{name} {fmt(value)} (at least {fmt(limit)})"


def _at_most(name, value, limit, typical, unit):
    """(score, how far past the limit as a fraction of it (0 when within), reason)."""
    if not np.isfinite(value):
        return 0.0, _UNMEASURED, f"{name} not measurable (at most {limit:.3g}{unit} allowed)"
    past = (value - limit) / limit if value > limit else 0.0
    return (
        _score(value, limit, typical),
        past,
        f"{name} {value:.3g}{unit} (at most {limit:.3g}{unit})",
    )
