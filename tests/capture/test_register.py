"""Motion registration: known shifts and scales between frames lit from different lights."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture import FrameSet, SyntheticBooth, apply_registration, register_frames, subtract_ambient
from capture._register import Registration, irradiance_gains
from tests.conftest import require_dataset


@pytest.fixture(scope="module")
def booth():
    return SyntheticBooth(seed=0)


@pytest.fixture(scope="module")
def static_walker(booth):
    params = booth.session_parameters(3, 1, motion=False)
    fs, truth = booth.render_walker(3, 1, params=params)
    return fs, truth, params


def _similarity(scale, tx, ty, centre):
    cx, cy = centre
    return np.array([[scale, 0.0, cx - scale * cx + tx], [0.0, scale, cy - scale * cy + ty]])


def _face_error(w_est, w_true, mask):
    """RMS distance in pixels between two warps over the pixels of ``mask``."""
    rows, cols = np.nonzero(mask)
    pts = np.stack([cols, rows], axis=1)[::7].astype(float)
    d = pts @ (w_est[:, :2] - w_true[:, :2]).T + (w_est[:, 2] - w_true[:, 2])
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def _walker_warps(static_walker, n, velocity_px):
    """The static walker's ambient-free frames and truth, and the true warps of n frames.

    A walker moving at a constant ``velocity_px`` (columns, rows per frame) that comes
    closer by +0.6 % scale per frame. Returns (frameset, ambient-free, truth, warps).
    """
    fs, truth, _ = static_walker
    af, _ = subtract_ambient(fs)
    h, w = fs.shape
    centre = ((w - 1) / 2, (h - 1) / 2)
    vx, vy = velocity_px
    true = [_similarity(1.0 / (1.0 - 0.006 * k), vx * k, vy * k, centre) for k in range(n)]
    return fs, af, truth, true


def test_known_warps_recovered_despite_changing_light(static_walker):
    fs, af, truth, true = _walker_warps(static_walker, 4, (1.2, -0.8))
    h, w = fs.shape
    face = truth.face_mask
    frames = np.stack(
        [
            # Forward warp: frame k at true_k(p) shows what the reference shows at p.
            cv2.warpAffine(af.frames[k], true[k], (w, h), flags=cv2.INTER_CUBIC)
            for k in range(4)
        ]
    )
    frames = np.maximum(frames, 0.0)
    ours = register_frames(frames)
    free = register_frames(frames, model="independent")
    plain = register_frames(frames, model="independent", method="intensity")
    err_ours = [_face_error(ours.warps[k], true[k], face) for k in range(1, 4)]
    err_free = [_face_error(free.warps[k], true[k], face) for k in (1, 3)]
    err_plain = [_face_error(plain.warps[k], true[k], face) for k in (1, 3)]
    assert max(err_ours) < 0.2, err_ours
    assert np.mean(err_ours) < 0.15, err_ours
    # Frames lit from a light next to the reference's align on their own too; plain
    # intensity alignment is pulled by the moving shading and is clearly worse.
    assert max(err_free) < 0.45, err_free
    assert np.mean(err_plain) > 2.0 * np.mean(err_free), (err_plain, err_free)
    assert ours.warps[0] == pytest.approx(np.eye(3)[:2])
    assert ours.scale[3] == pytest.approx(1.0 / (1.0 - 0.018), abs=2e-3)


def test_constant_velocity_walker_and_dark_frame(booth, static_walker):
    _, _, params = static_walker
    p = dict(params)
    d = p["distance_m"]
    f = booth.rig.focal_px
    cx, cy = booth.rig.principal_point
    vel = [2.0 * d / f, -1.5 * d / f, 0.008 * d]
    p["velocity_m_per_frame"] = vel
    fs, truth = booth.render_walker(3, 1, params=p)

    def true_warp(k):
        sh = k * np.asarray(vel)
        dn = d - sh[2]
        s = d / dn
        return np.array(
            [[s, 0, cx - s * cx + f * sh[0] / dn], [0, s, cy - s * cy - f * sh[1] / dn]]
        )

    reg = register_frames(fs)
    errs = [_face_error(reg.warps[k], true_warp(k), truth.face_mask) for k in range(1, 4)]
    assert max(errs) < 0.5, errs
    assert np.mean(errs) < 0.3, errs
    assert reg.dark_warp is not None
    assert _face_error(reg.dark_warp, true_warp(4), truth.face_mask) < 0.7
    aligned = apply_registration(fs, reg)
    assert aligned.meta["registration"]["method"] == "highpass"
    assert aligned.dark is not None and aligned.dark.shape == fs.shape
    # After alignment the ambient-free frames match the motion-free rendering better.
    p0 = dict(p, velocity_m_per_frame=[0.0, 0.0, 0.0])
    still, _ = booth.render_walker(3, 1, params=p0)
    face = truth.face_mask
    ref = subtract_ambient(still)[0].frames
    before = subtract_ambient(fs)[0].frames
    after = subtract_ambient(aligned)[0].frames
    e_before = np.abs(before[3] - ref[3])[face].mean()
    e_after = np.abs(after[3] - ref[3])[face].mean()
    assert e_after < 0.5 * e_before


def _three_frame_registration(warps, shape):
    """A Registration of three frames with the given warps (2, 3) and no figures."""
    return Registration(
        warps=warps,
        reference=0,
        shape=shape,
        method="intensity",
        residual_before=np.zeros(3),
        residual_after=np.zeros(3),
        iterations=np.zeros(3, int),
        converged=np.ones(3, bool),
        overlap=np.ones(3),
    )


def test_apply_registration_checks():
    frames = np.random.default_rng(0).random((3, 40, 50)).astype(np.float32)
    reg = _three_frame_registration(np.stack([np.eye(3)[:2]] * 3), (40, 50))
    assert np.array_equal(apply_registration(frames, reg), frames)
    with pytest.raises(ValueError, match=r"frames must have shape \(3, 40, 50\)"):
        apply_registration(frames[:, :30], reg)
    with pytest.raises(ValueError, match="interpolation must be one of"):
        apply_registration(frames, reg, interpolation="nearest")


def test_register_input_errors():
    frames = np.random.default_rng(0).random((3, 64, 64)).astype(np.float32)
    with pytest.raises(ValueError, match="method must be one of"):
        register_frames(frames, method="phase")
    with pytest.raises(ValueError, match=r"reference must be a frame index in \[0, 2\]"):
        register_frames(frames, reference=3)
    with pytest.raises(ValueError, match="non-negative"):
        register_frames(frames - 1.0)
    with pytest.raises(ValueError, match="at least 3 frames"):
        register_frames(frames[:2])


def test_irradiance_gains_inverse_square():
    s = np.array([1.0, 1.01, 1.02])
    warps = np.stack([np.array([[k, 0.0, 0.0], [0.0, k, 0.0]]) for k in s])
    reg = _three_frame_registration(warps, (10, 10))
    lights = np.array([[0.8, 0.0, 0.0], [0.0, 0.6, 0.0], [-0.7, -0.2, 0.1]])
    g = irradiance_gains(reg, lights, subject_distance_m=2.0)
    for k in range(3):
        near = np.array([0.0, 0.0, -2.0 / s[k]])
        far = np.array([0.0, 0.0, -2.0])
        expected = np.sum((lights[k] - near) ** 2) / np.sum((lights[k] - far) ** 2)
        assert g[k] == pytest.approx(expected, rel=1e-12)
    assert g[0] == 1.0 and g[2] < g[1] < 1.0
    frames = np.full((3, 10, 10), 0.5, dtype=np.float32)
    out = apply_registration(frames, reg, irradiance="inverse-square", light_positions=lights)
    # Only the scale of the flash light changes here (the warps scale about the origin,
    # so compare a pixel that stays inside).
    assert out[2, 1, 1] == pytest.approx(0.5 * g[2], rel=1e-5)
    with pytest.raises(ValueError, match="needs light_positions"):
        apply_registration(frames, reg, irradiance="inverse-square")


def test_flash_lit_mask_ignores_a_static_background(static_walker):
    fs, af, truth, true = _walker_warps(static_walker, 5, (1.5, -1.0))
    h, w = fs.shape
    face = truth.face_mask
    # A room-lit, high-contrast background that does not move (posters, a window frame).
    rows, cols = np.mgrid[0:h, 0:w]
    background = np.where(((rows // 12) + (cols // 12)) % 2 == 0, 0.35, 0.05).astype(np.float32)
    subject = truth.object_mask.astype(np.float32)

    def forward(img, k):
        return cv2.warpAffine(img, true[k], (w, h), flags=cv2.INTER_LINEAR)

    frames = []
    for k in range(4):
        cover = forward(subject, k)
        frames.append(forward(af.frames[k], k) + background * (1.0 - cover))
    dark = background * (1.0 - forward(subject, 4))
    scene = FrameSet(
        frames=np.stack(frames),
        dark=dark,
        light_ids=fs.light_ids,
        timestamps=np.arange(4) * 0.01,
        dark_timestamp=0.04,
        light_positions=fs.light_positions,
    )
    lit = register_frames(scene)
    # The raw frames alone (no dark frame to tell flash light from room light).
    raw = register_frames(scene.frames, timestamps=scene.timestamps)
    assert lit.meta["mask"] == "flash-lit" and raw.meta["mask"] == "all"
    err_lit = [_face_error(lit.warps[k], true[k], face) for k in range(1, 4)]
    err_raw = [_face_error(raw.warps[k], true[k], face) for k in range(1, 4)]
    assert max(err_lit) < 0.3, err_lit
    assert np.mean(err_raw) > 2.0 * np.mean(err_lit), (err_raw, err_lit)
    assert _face_error(lit.dark_warp, true[4], face) < 0.5


def test_known_warps_on_real_yaleb_faces(datasets):
    # Real faces under real lights from different sides (Yale B, subject 01). Their own
    # small offsets are unknown (the subject may move between shots), so the known warp
    # must be recovered on top of what the frames show unwarped: T_k o B_k.
    root = require_dataset(datasets, "yaleb_cropped") / "yaleB01"
    names = ["A+000E+00", "A+025E+00", "A-025E+00", "A+000E+20", "A+050E+00", "A-050E+00"]
    paths = [root / f"yaleB01_P00{n}.pgm" for n in names]
    if not all(p.exists() for p in paths):
        pytest.skip(f"Yale B subject 01 frames not found under {root}")
    ims = np.stack(
        [(cv2.imread(str(p), cv2.IMREAD_UNCHANGED) / 255.0) ** 2.2 for p in paths]
    ).astype(np.float32)
    n, h, w = ims.shape
    centre = ((w - 1) / 2, (h - 1) / 2)
    true = [_similarity(1.0 / (1.0 - 0.006 * k), 1.0 * k, -0.6 * k, centre) for k in range(n)]
    warped = np.stack(
        [
            cv2.warpAffine(
                ims[k], true[k], (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT
            )
            for k in range(n)
        ]
    )
    warped = np.maximum(warped, 0.0)
    inner = np.zeros((h, w), dtype=bool)
    inner[20:-20, 20:-20] = True
    base = register_frames(ims, model="independent")
    ours = register_frames(warped, model="independent")
    plain = register_frames(warped, model="independent", method="intensity")
    errs, errs_plain = [], []
    for k in range(1, n):
        expected = (np.vstack([true[k], [0, 0, 1]]) @ np.vstack([base.warps[k], [0, 0, 1]]))[:2]
        errs.append(_face_error(ours.warps[k], expected, inner))
        errs_plain.append(_face_error(plain.warps[k], true[k], inner))
    assert max(errs) < 0.15, errs
    # The frames' own offsets are small (a still subject); plain intensity is misled.
    assert max(_face_error(base.warps[k], np.eye(3)[:2], inner) for k in range(1, n)) < 2.0
    assert max(errs_plain) > 2.0, errs_plain
