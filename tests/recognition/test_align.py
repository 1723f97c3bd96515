"""Alignment: an analytic face rendered in known poses lands on the same canonical grid."""

from __future__ import annotations

import numpy as np
import pytest

from recognition import AlignedFace, align_face


def _f(u, v):
    """Height (mm) of a symmetric analytic face over canonical (u, v) in mm."""
    head = 100.0 * np.sqrt(np.clip(1 - (u / 90.0) ** 2 - (v / 120.0) ** 2, 0.05, None)) - 100.0
    nose = 20.0 * np.exp(-(u**2) / 128.0 - v**2 / 392.0)
    bridge = 6.0 * np.exp(-(u**2) / 72.0 - (v - 25.0) ** 2 / 300.0)
    eyes = -6.0 * np.exp(-((np.abs(u) - 32.0) ** 2 + (v - 30.0) ** 2) / 200.0)
    mouth = -2.0 * np.exp(-(u**2) / 800.0 - (v + 35.0) ** 2 / 32.0)
    chin = 5.0 * np.exp(-(u**2) / 450.0 - (v + 62.0) ** 2 / 200.0)
    brow = 3.0 * np.exp(-((v - 45.0) ** 2) / 72.0) * np.exp(-(u**2) / 3000.0)
    cheek = 4.0 * np.exp(-((np.abs(u) - 38.0) ** 2 + (v + 5.0) ** 2) / 300.0)
    return head + nose + bridge + eyes + mouth + chin + brow + cheek


def _grad(u, v, e=1e-3):
    return (_f(u + e, v) - _f(u - e, v)) / (2 * e), (_f(u, v + e) - _f(u, v - e)) / (2 * e)


def _rot(yaw, pitch, roll):
    y, p, r = np.deg2rad([yaw, pitch, roll])
    ry = np.array([[np.cos(y), 0, np.sin(y)], [0, 1, 0], [-np.sin(y), 0, np.cos(y)]])
    rx = np.array([[1, 0, 0], [0, np.cos(p), -np.sin(p)], [0, np.sin(p), np.cos(p)]])
    rz = np.array([[np.cos(r), -np.sin(r), 0], [np.sin(r), np.cos(r), 0], [0, 0, 1]])
    return rz @ ry @ rx


S = 0.8  # mm per pixel
SHAPE = (280, 240)


def _render(yaw, pitch, roll, shift_mm=(0.0, 0.0)):
    """Orthographic height, normals and mask of the face posed by (yaw, pitch, roll)."""
    Rp = _rot(yaw, pitch, roll)
    t = np.array([SHAPE[1] / 2 * S + shift_mm[0], -SHAPE[0] / 2 * S + shift_mm[1], 500.0])
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(float)
    x, y = cols * S, -rows * S
    b = Rp.T @ np.array([0.0, 0.0, 1.0])
    a = np.einsum("ij,...j->...i", Rp.T, np.stack([x, y, np.zeros_like(x)], -1) - t)
    zeta = np.full(x.shape, 500.0)
    for _ in range(30):
        q = a + zeta[..., None] * b
        gu, gv = _grad(q[..., 0], q[..., 1])
        g = q[..., 2] - _f(q[..., 0], q[..., 1])
        zeta = zeta - g / (b[2] - gu * b[0] - gv * b[1])
    q = a + zeta[..., None] * b
    u, v = q[..., 0], q[..., 1]
    ok = np.abs(q[..., 2] - _f(u, v)) < 1e-3
    ok &= (u / 68.0) ** 2 + ((v - 5.0) / 88.0) ** 2 < 1
    ok &= ((np.abs(u) - 32.0) / 12.0) ** 2 + ((v - 30.0) / 6.0) ** 2 > 1  # the eyes are holes
    gu, gv = _grad(u, v)
    n = np.stack([-gu, -gv, np.ones_like(u)], -1)
    n = np.einsum("ij,...j->...i", Rp, n / np.linalg.norm(n, axis=-1, keepdims=True))
    height = np.where(ok, zeta + t[2] - 500.0, np.nan)
    n[~ok] = np.nan
    albedo = np.where(ok, 0.5 + 0.2 * np.tanh(u / 30.0) ** 2, np.nan)
    return height, n, ok, albedo, Rp, t


def _angle(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


@pytest.fixture(scope="module")
def frontal_render():
    return _render(0, 0, 0)


@pytest.fixture(scope="module")
def frontal(frontal_render):
    h, n, m, a, Rp, t = frontal_render
    return align_face(h, n, m, S, a, grid_size=48, extent_mm=150.0), Rp, t


@pytest.mark.parametrize(
    "pose, shift", [((8.0, -6.0, 4.0), (7.0, -5.0)), ((-10.0, 9.0, -5.0), (-6.0, 4.0))]
)
def test_posed_face_matches_frontal(frontal, pose, shift):
    ref, _, t0 = frontal
    h, n, m, a, Rp, t = _render(*pose, shift_mm=shift)
    got = align_face(h, n, m, S, a, grid_size=48, extent_mm=150.0)
    assert isinstance(got, AlignedFace)
    assert got.normals.shape == (48, 48, 3) and got.normals.dtype == np.float32
    both = ref.mask & got.mask
    assert both.sum() > 0.85 * ref.mask.sum()  # edges foreshortened by the pose are lost
    err = _angle(ref.normals[both], got.normals[both])
    assert np.median(err) < 1.0
    assert np.percentile(err, 95) < 3.0
    dh = got.height[both] - ref.height[both]
    assert np.median(np.abs(dh)) < 0.3
    # the estimated pose relative to the frontal estimate is the rendered pose
    rel = got.rotation.T @ ref.rotation  # camera <- canonical (posed) <- camera (frontal)
    assert np.degrees(np.arccos(np.clip((np.trace(rel @ Rp.T) - 1) / 2, -1, 1))) < 1.0
    assert got.yaw - ref.yaw == pytest.approx(pose[0], abs=1.0)
    assert got.roll - ref.roll == pytest.approx(pose[2], abs=1.0)
    # the nose tip found in the posed image is the same physical point as in the frontal one
    q = ref.nose_tip_mm - t0  # canonical function coordinates (frontal: Rp = I)
    p = Rp @ q + t
    row, col = -p[1] / S, p[0] / S
    assert np.hypot(got.nose_tip_px[0] - row, got.nose_tip_px[1] - col) < 1.5


def test_frontal_geometry(frontal):
    f, _, t0 = frontal
    # the nose tip of the analytic face is on its symmetry plane u = 0, near v = 0
    tip = f.nose_tip_mm - t0
    assert abs(tip[0]) < 0.5 and abs(tip[1]) < 3.0
    assert abs(f.roll) < 0.5 and abs(f.yaw) < 0.5
    assert f.asymmetry_mm < 0.2
    # canonical height is 0 at the tip and negative elsewhere; normals point outward
    assert np.nanmax(f.height) < 0.5
    assert np.all(f.normals[f.mask][:, 2] > 0)
    assert np.all(np.isnan(f.normals[~f.mask]))
    # left-right mirror symmetry of the aligned normal map (x flips sign)
    mirrored = f.normals[:, ::-1] * np.array([-1, 1, 1], dtype=np.float32)
    both = f.mask & f.mask[:, ::-1]
    # the grid is centred on u = 0, so mirroring columns mirrors u
    assert np.median(_angle(f.normals[both], mirrored[both])) < 1.0


def test_bad_inputs(frontal_render):
    h, n, m, a, _, _ = frontal_render
    with pytest.raises(ValueError, match="no face found"):
        align_face(h, n, np.zeros_like(m), S)
    with pytest.raises(ValueError, match=r"mask must have shape \(280, 240\)"):
        align_face(h, n, m[:10], S)
    with pytest.raises(ValueError, match="mm_per_pixel must be a positive number"):
        align_face(h, n, m, -1.0)
    with pytest.raises(ValueError, match=r"normals must have shape \(H, W, 3\)"):
        align_face(h, n[..., :2], m, S)


def test_synthetic_booth_sessions_align_alike():
    """Two passes of one synthetic walker (different pose and expression) align alike."""
    from capture import SyntheticBooth

    booth = SyntheticBooth(seed=0)
    faces, poses = [], []
    for session in (0, 1):
        _, truth = booth.render_walker(2, session, motion=False)
        faces.append(
            align_face(
                truth.height_mm, truth.normals, truth.face_mask, truth.mm_per_pixel, truth.albedo
            )
        )
        poses.append(truth.pose)
    a, b = faces
    both = a.mask & b.mask
    assert both.sum() > 0.8 * min(a.mask.sum(), b.mask.sum())
    assert np.median(_angle(a.normals[both], b.normals[both])) < 3.0
    # pose differences between the passes are recovered (the person's own axis cancels)
    assert b.yaw - a.yaw == pytest.approx(poses[1]["yaw"] - poses[0]["yaw"], abs=1.5)
    assert b.roll - a.roll == pytest.approx(poses[1]["roll"] - poses[0]["roll"], abs=1.5)


def _nose_holes(render, flank_sign, flank_u, flank_v, tip_radius):
    """The render with one flank of the nose and its tip masked out, as a reconstruction
    masks a shadowed or glossy nose (a one-sided hole next to the nose tip).

    The flank is ``flank_u[0] < flank_sign * u < flank_u[1]``, ``flank_v[0] < v <
    flank_v[1]`` in the face's own (u, v), the tip a disc of ``tip_radius`` mm.
    """
    height, n, m, albedo, Rp, t = render
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(float)
    # the face coordinates of each pixel's surface point, from its height and the pose
    q = np.einsum("ij,...j->...i", Rp.T, np.stack([cols * S, -rows * S, height], -1) - t)
    u, v = q[..., 0], q[..., 1]
    flank = (flank_sign * u > flank_u[0]) & (flank_sign * u < flank_u[1])
    flank &= (v > flank_v[0]) & (v < flank_v[1])
    tip = u**2 + (v + 1.0) ** 2 < tip_radius**2
    keep = m & ~flank & ~tip
    return (
        np.where(keep, height, np.nan),
        np.where(keep[..., None], n, np.nan),
        keep,
        np.where(keep, albedo, np.nan),
    )


@pytest.mark.parametrize(
    "pose, holes, tip_tol_px, normal_tol_deg",
    [
        ((8.0, 9.0, 3.0), (1.0, (2.0, 16.0), (-14.0, 22.0), 4.0), 1.5, 1.0),
        ((-9.0, -7.0, -4.0), (-1.0, (1.0, 20.0), (-14.0, 35.0), 6.0), 3.0, 1.5),
        ((6.0, 10.0, 0.0), (-1.0, (1.0, 20.0), (-14.0, 35.0), 6.0), 3.0, 1.5),
    ],
)
def test_masked_nose_flank_and_tip(frontal, pose, holes, tip_tol_px, normal_tol_deg):
    """A hole over one flank of the nose and its tip does not turn or shift the frame.

    Without the holes filled, the vector area of the remaining skin leans toward the
    present flank, the nose tip moves to the hole's rim and the symmetry fit follows
    it: 6-22 degrees and 6-65 mm off on these renders, as on the synthetic booth's PCA
    faces whose reconstruction masks a shadowed nose flank. The filled tip is a little
    flatter than the real one, so the larger tip hole moves the tip by up to ~2 mm (and
    the grid with it: a median normal difference of ~1.1 degrees).
    """
    ref, _, t0 = frontal
    render = _render(*pose, shift_mm=(4.0, -3.0))
    Rp, t = render[4], render[5]
    h, n, m, a = _nose_holes(render, *holes)
    got = align_face(h, n, m, S, a, grid_size=48, extent_mm=150.0)
    rel = got.rotation.T @ ref.rotation
    assert np.degrees(np.arccos(np.clip((np.trace(rel @ Rp.T) - 1) / 2, -1, 1))) < 1.5
    p = Rp @ (ref.nose_tip_mm - t0) + t
    row, col = -p[1] / S, p[0] / S
    assert np.hypot(got.nose_tip_px[0] - row, got.nose_tip_px[1] - col) < tip_tol_px
    # the holes stay holes on the grid (the filled values only guide the alignment)
    assert got.mask.sum() < 0.97 * ref.mask.sum()
    both = ref.mask & got.mask
    assert np.median(_angle(ref.normals[both], got.normals[both])) < normal_tol_deg


@pytest.mark.parametrize("pose, cut_mm", [((8.0, 9.0, 3.0), 35.0), ((-9.0, -7.0, -4.0), 28.0)])
def test_one_cheek_missing(frontal, pose, cut_mm):
    """Skin missing on one side of the outline (u > cut_mm) does not turn the frame.

    The vector area of the skin that is present leans toward it (6-8.5 degrees off on
    these renders); the mirror-completed patch keeps the axis in the symmetry plane.
    """
    ref, _, t0 = frontal
    h, n, m, a, Rp, t = _render(*pose, shift_mm=(4.0, -3.0))
    rows, cols = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(float)
    q = np.einsum("ij,...j->...i", Rp.T, np.stack([cols * S, -rows * S, h], -1) - t)
    keep = m & ~(q[..., 0] > cut_mm)
    got = align_face(
        np.where(keep, h, np.nan),
        np.where(keep[..., None], n, np.nan),
        keep,
        S,
        grid_size=48,
        extent_mm=150.0,
    )
    rel = got.rotation.T @ ref.rotation
    assert np.degrees(np.arccos(np.clip((np.trace(rel @ Rp.T) - 1) / 2, -1, 1))) < 1.0
    p = Rp @ (ref.nose_tip_mm - t0) + t
    assert np.hypot(got.nose_tip_px[0] + p[1] / S, got.nose_tip_px[1] - p[0] / S) < 1.0


def test_fill_holes_reproduces_quadratics():
    """The thin-plate fill is exact for a quadratic height (its Laplacian is constant)."""
    from recognition._align import _fill_holes

    rows, cols = np.mgrid[0:60, 0:70].astype(float)
    x, y = cols * S, -rows * S
    height = 30.0 - 0.01 * (x - 25.0) ** 2 - 0.02 * (y + 20.0) ** 2 + 0.004 * x * y
    valid = np.ones(height.shape, bool)
    valid[:2] = valid[-2:] = False
    valid[:, :2] = valid[:, -2:] = False
    valid[20:32, 15:40] = False  # a hole
    valid[40:44, 50:53] = False  # and another
    filled, normals, holes = _fill_holes(np.where(valid, height, np.nan), valid, S)
    assert holes.sum() == 12 * 25 + 4 * 3
    np.testing.assert_allclose(filled[holes], height[holes], atol=1e-6)
    dx = -0.02 * (x - 25.0) + 0.004 * y
    dy = -0.04 * (y + 20.0) + 0.004 * x
    g = np.stack([-dx, -dy, np.ones_like(x)], -1)
    g /= np.linalg.norm(g, axis=-1, keepdims=True)
    assert np.max(_angle(normals[holes], g[holes])) < 0.05
    assert np.all(np.isnan(filled[~valid & ~holes]))
