"""Flatbed capture: Procrustes, checkerboard registration of simulated scans, scan files."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture import procrustes, read_scan, register_scans, simulate_flatbed, write_scan


@pytest.fixture(scope="module")
def sim():
    return simulate_flatbed((384, 400), seed=3)


def _rot(deg):
    t = np.deg2rad(deg)
    return np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])


def _map_error_px(estimated, true, roi):
    """RMS over the crop of the distance between two maps' images of scan-0 pixels."""
    x, y, w, h = roi
    rr, cc = np.mgrid[y : y + h : 4, x : x + w : 4]
    u = np.stack([cc.ravel(), rr.ravel()], axis=1).astype(float)

    def inverse(T):
        Ai = np.linalg.inv(T[:, :2])
        return u @ Ai.T - Ai @ T[:, 2]

    d = inverse(estimated) - inverse(true)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


@pytest.mark.parametrize("angle", [0.0, 3.0, 89.2, 180.0, 271.5, -45.0])
def test_procrustes_recovers_rotation_and_translation(angle):
    rng = np.random.default_rng(int(abs(angle) * 10))
    src = rng.uniform(-50, 50, size=(30, 2))
    R = _rot(angle)
    t = np.array([12.5, -7.25])
    dst = src @ R.T + t + rng.normal(0, 1e-3, size=src.shape)
    R_est, t_est, rms = procrustes(src, dst)
    np.testing.assert_allclose(R_est, R, atol=1e-4)
    np.testing.assert_allclose(t_est, t, atol=1e-3)
    assert rms < 3e-3
    assert np.isclose(np.linalg.det(R_est), 1.0)


def test_procrustes_refuses_a_reflection():
    rng = np.random.default_rng(1)
    src = rng.uniform(-50, 50, size=(40, 2))
    mirrored = src * np.array([-1.0, 1.0]) + np.array([3.0, 4.0])
    R_est, _, rms = procrustes(src, mirrored)
    assert np.isclose(np.linalg.det(R_est), 1.0)  # never a mirror
    assert rms > 10.0  # so a mirrored set does not fit


def test_procrustes_checks_its_inputs():
    with pytest.raises(ValueError, match=r"source must have shape \(N, 2\)"):
        procrustes(np.zeros((4, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="target must have the same shape"):
        procrustes(np.zeros((4, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="at least 2 points"):
        procrustes(np.zeros((1, 2)), np.zeros((1, 2)))


def test_registration_of_simulated_scans_is_subpixel(sim):
    reg = register_scans(list(sim.scans), pattern_size=sim.pattern_size)
    np.testing.assert_allclose(reg.rotations_deg, sim.rotations_deg, atol=0.05)
    for k in range(1, 4):
        assert _map_error_px(reg.transforms[k], sim.transforms[k], reg.roi) <= 0.1
    assert 0 < reg.corner_residual_rms_px < 0.5
    # the automatic crop holds the coin and keeps off the board
    x, y, w, h = reg.roi
    assert sim.object_mask[y : y + h, x : x + w].sum() >= 0.95 * sim.object_mask.sum()
    assert not np.any(sim.board_mask[y : y + h, x : x + w] & reg.mask)
    assert reg.scans.shape == (4, h, w) and reg.scans.dtype == np.float32
    # the warped scans agree with the first one on the flat plate
    coin = sim.object_mask[y : y + h, x : x + w].astype(np.uint8)
    plate = reg.mask & ~cv2.dilate(coin, np.ones((21, 21), np.uint8)).astype(bool)
    for k in (1, 2, 3):
        assert np.std(reg.scans[k][plate] - reg.scans[0][plate]) < 1.6 * sim.noise


def test_registration_accepts_the_other_turning_direction(sim):
    order = [0, 3, 2, 1]  # the clamp turned clockwise: -90, -180, -270
    reg = register_scans([sim.scans[k] for k in order], pattern_size=sim.pattern_size)
    expected = sim.rotations_deg[order] - np.array([0.0, 360.0, 360.0, 360.0])
    np.testing.assert_allclose(reg.rotations_deg, expected, atol=0.05)


def test_registration_with_a_given_roi(sim):
    reg = register_scans(list(sim.scans), pattern_size=sim.pattern_size, roi=(10, 200, 100, 50))
    assert reg.roi == (10, 200, 100, 50) and reg.scans.shape == (4, 50, 100)
    with pytest.raises(ValueError, match="roi must lie inside the first scan"):
        register_scans(list(sim.scans), pattern_size=sim.pattern_size, roi=(350, 0, 100, 50))


def test_registration_errors_are_clear(sim):
    scans = list(sim.scans)
    with pytest.raises(ValueError, match=r"scan 2 must have the same shape as scan 0 \(384, 400\)"):
        register_scans([scans[0], scans[1], scans[2][:-1], scans[3]])
    blank = np.full_like(scans[0], 0.8)
    with pytest.raises(ValueError, match="scan 3: no checkerboard with 9x6 inner corners"):
        register_scans([scans[0], scans[1], scans[2], blank])
    with pytest.raises(ValueError, match="order 0, 90, 180, 270"):
        register_scans([scans[0], scans[2], scans[1], scans[3]])
    with pytest.raises(ValueError, match="4 images"):
        register_scans(scans[:3])


def test_simulator_is_deterministic_and_consistent():
    a = simulate_flatbed((160, 160), seed=5, noise=0.0)
    b = simulate_flatbed((160, 160), seed=5, noise=0.0)
    np.testing.assert_array_equal(a.scans, b.scans)
    # the first scan is albedo * cos(normal, lamp) off the board
    a_ = np.deg2rad(a.alpha_deg)
    lamp = np.array([0.0, np.cos(a_), np.sin(a_)])
    expected = a.albedo * np.maximum(a.normals @ lamp, 0)
    off = ~a.board_mask
    np.testing.assert_allclose(a.scans[0][off], expected[off], atol=1e-6)
    c = simulate_flatbed((160, 160), seed=6, noise=0.0)
    assert not np.allclose(a.rotations_deg, c.rotations_deg)


def test_read_scan_converts_colour_and_bit_depth(tmp_path):
    rgb = np.zeros((4, 5, 3), dtype=np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2] = 200, 100, 50  # R, G, B
    cv2.imwrite(str(tmp_path / "c.png"), rgb[..., ::-1])  # OpenCV writes BGR
    img = read_scan(tmp_path / "c.png")
    np.testing.assert_allclose(img, (0.299 * 200 + 0.587 * 100 + 0.114 * 50) / 255, atol=1e-6)
    grey = (np.arange(20, dtype=np.uint16).reshape(4, 5) * 3000).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "g.tif"), grey)
    np.testing.assert_allclose(read_scan(tmp_path / "g.tif"), grey / 65535.0, atol=1e-7)
    values = np.linspace(0, 1, 30).reshape(5, 6)
    write_scan(tmp_path / "w.png", values)
    np.testing.assert_allclose(read_scan(tmp_path / "w.png"), values, atol=1e-5)
    np.testing.assert_allclose(read_scan(tmp_path / "w.png", gamma=2.2), values**2.2, atol=5e-5)
    with pytest.raises(ValueError, match="gamma must be positive"):
        read_scan(tmp_path / "w.png", gamma=0.0)
    with pytest.raises(FileNotFoundError, match="scan not found"):
        read_scan(tmp_path / "missing.png")
    (tmp_path / "bad.png").write_bytes(b"not an image")
    with pytest.raises(OSError, match="could not read"):
        read_scan(tmp_path / "bad.png")


def test_square_board_orderings_are_resolved():
    # a 6x6-corner board looks the same after quarter turns: the turn order decides
    sim = simulate_flatbed((320, 320), pattern_size=(6, 6), seed=8)
    reg = register_scans(list(sim.scans), pattern_size=(6, 6))
    np.testing.assert_allclose(reg.rotations_deg, sim.rotations_deg, atol=0.05)
    for k in range(1, 4):
        assert _map_error_px(reg.transforms[k], sim.transforms[k], reg.roi) <= 0.1
    order = [0, 3, 2, 1]  # and turned the other way
    back = register_scans([sim.scans[k] for k in order], pattern_size=(6, 6))
    expected = sim.rotations_deg[order] - np.array([0.0, 360.0, 360.0, 360.0])
    np.testing.assert_allclose(back.rotations_deg, expected, atol=0.05)


def test_largest_rectangle_on_tiny_grids():
    from capture._flatbed import _largest_rectangle

    assert _largest_rectangle(np.zeros((2, 3), bool)) == (0, 0, 0, 0)
    assert _largest_rectangle(np.ones((2, 3), bool)) == (0, 0, 3, 2)
    grid = np.array(
        [
            [1, 1, 0, 0],
            [1, 1, 1, 1],
            [0, 1, 1, 1],
            [0, 1, 1, 1],
        ],
        bool,
    )
    assert _largest_rectangle(grid) == (1, 1, 3, 3)  # x, y, w, h
    l_shape = np.array([[1, 0, 0], [1, 0, 0], [1, 1, 1]], bool)
    x, y, w, h = _largest_rectangle(l_shape)
    assert w * h == 3 and l_shape[y : y + h, x : x + w].all()
