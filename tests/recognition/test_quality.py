"""Capture quality on hand-made aligned faces: coverage, mirror asymmetry, score, reasons."""

import numpy as np
import pytest

from recognition import (
    AlignedFace,
    CaptureQuality,
    FaceRegion,
    QualityLimits,
    capture_quality,
    mirror_asymmetry_deg,
)

G = 64
SPACING = 170.0 / G


def _aligned(normals, mask, origin_u=-85.0 + SPACING / 2):
    return AlignedFace(
        normals=normals.astype(np.float32),
        albedo=np.full((G, G), np.nan, np.float32),
        height=np.zeros((G, G), np.float32),
        mask=mask,
        spacing_mm=SPACING,
        origin_mm=(origin_u, 90.0 - SPACING / 2),
        rotation=np.eye(3),
        yaw=0.0,
        pitch=0.0,
        roll=0.0,
        nose_tip_px=(0.0, 0.0),
        nose_tip_mm=np.zeros(3),
        asymmetry_mm=0.0,
        asymmetry_deg=0.0,
    )


def _tilted(theta_deg):
    """Every normal turned by theta about the vertical axis: its mirror is 2 theta away."""
    t = np.radians(theta_deg)
    return np.broadcast_to(np.array([np.sin(t), 0.0, np.cos(t)]), (G, G, 3)).copy()


def _dome():
    """Normals of a surface symmetric about u = 0 (a sphere cap around the grid's centre)."""
    u = (np.arange(G) - (G - 1) / 2) / G
    uu, vv = np.meshgrid(u, -u)
    n = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_a_mirror_symmetric_surface_has_no_asymmetry_and_a_turned_one_twice_its_turn():
    full = np.ones((G, G), dtype=bool)
    assert mirror_asymmetry_deg(_aligned(_dome(), full)) == pytest.approx(0.0, abs=1e-3)
    assert mirror_asymmetry_deg(_aligned(_tilted(4.0), full)) == pytest.approx(8.0, abs=1e-3)


def test_asymmetry_needs_a_grid_symmetric_about_the_plane():
    full = np.ones((G, G), dtype=bool)
    with pytest.raises(ValueError, match="aligned must be on a grid symmetric about u = 0"):
        mirror_asymmetry_deg(_aligned(_dome(), full, origin_u=-84.0))
    one_side = np.zeros((G, G), dtype=bool)
    one_side[:, : G // 2] = True  # nothing has a mirror image with values
    assert np.isnan(mirror_asymmetry_deg(_aligned(_dome(), one_side)))


def test_coverage_of_half_the_region_is_one_half():
    # the region is symmetric about u = 0 and the grid's cells sit at +-(k + 1/2) spacing
    half = np.zeros((G, G), dtype=bool)
    half[:, : G // 2] = True
    q = capture_quality(_aligned(_dome(), half), np.ones((8, 8), bool), np.zeros((8, 8)))
    assert q.coverage == pytest.approx(0.5)
    assert q.failed[0].startswith("coverage 50%")


def test_a_good_capture_scores_one_and_each_figure_past_its_limit_fails_by_name():
    lim = QualityLimits()
    full = np.ones((G, G), dtype=bool)
    face = _aligned(_dome(), full)
    box = np.zeros((10, 10), dtype=bool)
    box.flat[: int(round(100 * lim.typical_mask_fraction)) + 1] = True
    residual = np.full((10, 10), lim.typical_residual / 2)
    good = capture_quality(face, box, residual)
    assert isinstance(good, CaptureQuality) and good.passed and good.score == 1.0
    assert good.mask_fraction == pytest.approx(box.mean())
    assert good.to_dict()["failed"] == [] and good.to_dict()["passed"] is True

    sparse = np.zeros((10, 10), dtype=bool)
    sparse.flat[: int(100 * lim.min_mask_fraction) - 2] = True
    q = capture_quality(face, sparse, residual)
    assert [r.split(" ")[0] for r in q.failed] == ["mask"] and q.score == 0.0

    noisy = np.full((10, 10), 2 * lim.max_residual)
    q = capture_quality(face, box, noisy)
    assert [r.split(" ")[0] for r in q.failed] == ["photometric"]

    turned = _aligned(_tilted(lim.max_asymmetry_deg), full)  # 2x the limit
    q = capture_quality(turned, box, residual)
    assert [r.split(" ")[0] for r in q.failed] == ["asymmetry"]


def test_the_score_falls_linearly_to_zero_at_a_limit_and_the_worst_reason_comes_first():
    lim = QualityLimits()
    full = np.ones((G, G), dtype=bool)
    box = np.ones((10, 10), dtype=bool)
    mid = (lim.typical_residual + lim.max_residual) / 2
    q = capture_quality(_aligned(_dome(), full), box, np.full((10, 10), mid))
    assert q.score == pytest.approx(0.5)
    # no face region at all (nothing to mirror either) and the residual just past its
    # limit: the measured figures first, worst first, then the one not measurable
    cells = FaceRegion().cells(_aligned(_dome(), full))
    sparse = full & ~cells
    q = capture_quality(_aligned(_dome(), sparse), box, np.full((10, 10), 1.01 * lim.max_residual))
    assert [r.split(" ")[0] for r in q.failed] == ["coverage", "photometric", "asymmetry"]
    assert q.coverage == 0.0 and q.failed[2].startswith("asymmetry not measurable")


def test_inputs_are_checked():
    full = np.ones((G, G), dtype=bool)
    with pytest.raises(ValueError, match="aligned must be an AlignedFace"):
        capture_quality(object(), full, np.zeros((G, G)))
    with pytest.raises(ValueError, match="residual"):
        capture_quality(_aligned(_dome(), full), full, np.zeros((3, 3)))
