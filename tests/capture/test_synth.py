"""The synthetic booth against analytic ground truth."""

import cv2
import numpy as np
import pytest

from capture import PcaFaceModel, Rig, SyntheticBooth, default_rig
from tests.conftest import require_dataset


@pytest.fixture(scope="module")
def booth():
    return SyntheticBooth(seed=0)


@pytest.fixture(scope="module")
def still_walker(booth):
    return booth.render_walker(2, 0, motion=False)


def test_walker_frames_and_truth_are_consistent(booth, still_walker):
    fs, truth = still_walker
    assert fs.frames.shape == (4, 480, 640) and fs.frames.dtype == np.float32
    assert fs.dark.shape == (480, 640) and fs.bit_depth == 12
    assert fs.light_ids == booth.rig.light_ids and fs.rig == booth.rig.name
    # Integer codes of the stated bit depth.
    np.testing.assert_allclose(fs.frames * 4095, np.rint(fs.frames * 4095), atol=1e-3)
    face = truth.face_mask
    assert 0.05 < face.mean() < 0.4 and np.all(truth.object_mask[face])
    assert np.all(np.isfinite(truth.normals[truth.object_mask]))
    assert np.all(np.isnan(truth.normals[~truth.object_mask]))
    np.testing.assert_allclose(np.linalg.norm(truth.normals[face], axis=1), 1.0, atol=1e-5)
    # The face is the bright thing: lit minus dark is far brighter on the face than on the wall.
    lit = (fs.frames - fs.dark).mean(axis=0)
    assert np.median(lit[face]) > 5 * np.median(lit[~truth.object_mask])
    # The dark frame holds only the ambient light: much darker than the lit frames.
    assert fs.dark[face].mean() < 0.3 * fs.frames[:, face].mean()


def test_normals_are_the_normalised_gradient_of_the_height_map(booth, still_walker):
    _, truth = still_walker
    rig = booth.rig
    f, (cx, cy) = rig.focal_px, rig.principal_point
    h, w = truth.depth_m.shape
    cols, rows = np.meshgrid(np.arange(w), np.arange(h))
    depth = truth.depth_m.astype(np.float64)
    points = np.stack([(cols - cx) / f * depth, -(rows - cy) / f * depth, -depth], axis=-1)
    d_col = points[1:-1, 2:] - points[1:-1, :-2]
    d_row = points[2:, 1:-1] - points[:-2, 1:-1]
    normals = np.cross(d_row, d_col)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    inner = cv2.erode(truth.face_mask.astype(np.uint8), np.ones((5, 5), np.uint8))[1:-1, 1:-1] > 0
    cos = np.sum(normals * truth.normals[1:-1, 1:-1], axis=-1)[inner]
    angle = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert inner.sum() > 10000
    # Tolerance: the perspective finite differences of the height map against the renderer's
    # grid normals (0.5 mm grid, bilinear sampling) differ by a fraction of a degree.
    assert angle.mean() < 0.5 and np.percentile(angle, 95) < 1.5
    # The height map is the depth seen from the nominal plane, in mm.
    np.testing.assert_allclose(
        truth.height_mm, (rig.subject_distance_m - truth.depth_m) * 1000, atol=1e-2
    )


def test_matte_sphere_under_a_distant_light_follows_lamberts_law():
    base = default_rig()
    directions = np.array([[0.3, 0.2, 1.0], [-0.4, 0.1, 1.0], [0.0, -0.5, 1.0]])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    far = 1000.0
    rig = Rig(
        name="distant",
        image_size=base.image_size,
        focal_px=base.focal_px,
        principal_point=base.principal_point,
        light_ids=("a", "b", "c"),
        light_positions=directions * far + np.array([0, 0, -2.0]),
        light_intensities=np.full(3, far**2),  # irradiance 1 at the sphere
    )
    booth = SyntheticBooth(
        seed=1, rig=rig, bit_depth=16, full_well=1e9, read_noise=1e-6, exposure=0.9
    )
    fs, truth = booth.render_sphere(specular=0.0, ambient=0.0, albedo=0.8)
    n = truth.normals[truth.face_mask]
    for k in range(3):
        expected = 0.9 * 0.8 * np.clip(n @ directions[k], 0, None)
        measured = fs.frames[k][truth.face_mask]
        # Away from the rim (where a pixel mixes sphere and wall), Lambert's law holds to the
        # quantisation and the finite light distance.
        inner = (
            cv2.erode(truth.face_mask.astype(np.uint8), np.ones((5, 5), np.uint8))[truth.face_mask]
            > 0
        )
        np.testing.assert_allclose(measured[inner], expected[inner], atol=2e-3)


def test_reference_sphere_is_glossy_and_not_skin(booth):
    fs, truth = booth.render_sphere()
    assert truth.extra["radius_px"] == pytest.approx(
        booth.rig.focal_px * 0.06 / np.sqrt(4 - 0.06**2)
    )
    area = truth.face_mask.sum()
    assert area == pytest.approx(np.pi * truth.extra["radius_px"] ** 2, rel=0.02)
    matte, _ = booth.render_sphere(specular=0.0)
    lit = fs.frames - fs.dark
    lit_matte = matte.frames - matte.dark
    # A semi-glossy finish: each light leaves a highlight well above the matte paint's peak.
    for frame, frame_matte in zip(lit, lit_matte, strict=True):
        assert frame[truth.face_mask].max() > 1.1 * frame_matte[truth.face_mask].max()


def test_same_seed_same_bytes_other_seed_other_people():
    a = SyntheticBooth(seed=5).render_walker(1, 1)[0]
    b = SyntheticBooth(seed=5).render_walker(1, 1)[0]
    c = SyntheticBooth(seed=6).render_walker(1, 1)[0]
    assert a.frames.tobytes() == b.frames.tobytes() and a.dark.tobytes() == b.dark.tobytes()
    assert a.frames.tobytes() != c.frames.tobytes()
    ida = SyntheticBooth(seed=5).identity(1).params
    idc = SyntheticBooth(seed=6).identity(1).params
    assert ida["tip_height"] != idc["tip_height"]


def test_walking_motion_moves_the_face_between_frames(booth):
    params = booth.session_parameters(3, 0, motion=False)
    params["distance_m"] = 2.0
    still, _ = booth.render_walker(3, 0, params=params)
    px = 2.0 * 2.0 / booth.rig.focal_px  # 2 px per frame to the right, 1 px per frame down
    moving, _ = booth.render_walker(
        3, 0, params={**params, "velocity_m_per_frame": [px, -px / 2, 0.0]}
    )
    for k in range(1, 4):
        # Same light, so plain phase correlation finds the image motion of frame k.
        (dx, dy), _ = cv2.phaseCorrelate(
            np.float64(still.frames[k] - still.dark), np.float64(moving.frames[k] - moving.dark)
        )
        assert dx == pytest.approx(2.0 * k, abs=0.3) and dy == pytest.approx(1.0 * k, abs=0.3)


def test_identities_spread_like_real_faces():
    booth = SyntheticBooth(seed=3)
    from capture._synth_face import build_face

    heights = []
    for i in range(24):
        grid = build_face(booth.identity(i))
        heights.append(np.where(grid.skin, grid.height, np.nan))
    sd = np.nanstd(np.stack(heights), axis=0)
    # Real faces differ by a few millimetres per point (the Surrey model: median ~4 mm).
    assert 2.0 < np.nanmedian(sd) < 7.0


def test_cast_shadows_fall_beside_the_nose(booth):
    # A light from far to the side: the nose shadows the cheek next to it.
    from capture._synth_face import build_face
    from capture._synth_render import shadow_map

    grid = build_face(booth.identity(0))
    side = np.array([0.9, 0.0, 0.44])
    shadow = shadow_map(grid, side / np.linalg.norm(side))
    # Grid row of the nose tip's height; columns left of the nose (away from the light).
    tip_v = booth.identity(0).params["tip_v"]
    row = int(round((grid.v0 - (tip_v + 8)) / grid.step))
    col_nose = int(round((0.0 - grid.u0) / grid.step))
    assert shadow[row, col_nose - 20 : col_nose - 12].min() < 0.5  # shadowed strip left of the nose
    assert shadow[row, col_nose + 12 : col_nose + 20].min() > 0.9  # lit side


def test_pca_face_model_identities(datasets):
    folder = require_dataset(datasets, "sfm_face_model")
    model = PcaFaceModel(folder)
    booth = SyntheticBooth(seed=0, face_model=folder)
    fs, truth = booth.render_walker(0, 0, motion=False)
    assert truth.face_mask.mean() > 0.05
    v1 = model.sample_vertices(np.random.default_rng(1))
    v2 = model.sample_vertices(np.random.default_rng(2))
    per_vertex = np.linalg.norm(v1 - v2, axis=1)
    assert 1.0 < np.median(per_vertex) < 20.0
    a = booth.identity(0).mesh_height
    b = booth.identity(1).mesh_height
    both = np.isfinite(a) & np.isfinite(b)
    assert both.sum() > 10000 and np.nanmedian(np.abs(a - b)[both]) > 0.5


def test_pca_face_model_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="face model not found"):
        PcaFaceModel(tmp_path)
    np.savez(tmp_path / "sfm_shape_3448.npz", mean=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not a Surrey Face Model"):
        PcaFaceModel(tmp_path)


def test_bilinear_kernel_is_cv2_remap():
    # The ray march samples the face's height field with a compiled copy of cv2.remap's
    # bilinear interpolation (1/32-pixel coordinates, constant border).
    from capture._synth_kernels import sample

    rng = np.random.default_rng(3)
    img = (rng.normal(size=(61, 47)) * 50).astype(np.float32)
    gx = rng.uniform(-3.0, 50.0, 20000)
    gy = rng.uniform(-3.0, 64.0, 20000)
    ours = sample(img, gx, gy, -1000.0)
    ref = cv2.remap(
        img,
        gx.astype(np.float32).reshape(20, -1),
        gy.astype(np.float32).reshape(20, -1),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=-1000.0,
    ).ravel()
    # OpenCV's own vector and scalar paths differ in the last bit; a coordinate rounded
    # to the wrong 1/32 pixel would differ by ~1.
    np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-3)


def _march_reference(rays, face, rotation, centre_m, steps=36):
    """The vectorised ray march (every ray walks all steps) with cv2.remap samples."""
    from capture._synth_face import NO_SURFACE
    from capture._synth_render import _sample

    rt = rotation.T
    e = rays.reshape(-1, 3) @ rt.T * 1000.0
    o = (rt @ centre_m) * 1000.0
    w_top = float(face.height[face.height > NO_SURFACE / 2].max()) + 2.0
    ta = (w_top + o[2]) / e[:, 2]
    tb = (-5.0 + o[2]) / e[:, 2]
    height = face.height.astype(np.float32)

    def gap(t):
        gx, gy = face.to_grid(t * e[:, 0] - o[0], t * e[:, 1] - o[1])
        return t * e[:, 2] - o[2] - _sample(height, gx, gy, border=NO_SURFACE)

    lo, hi = ta.copy(), np.full(ta.shape, np.nan)
    prev = gap(ta)
    found = np.zeros(ta.shape, dtype=bool)
    for s in np.linspace(0.0, 1.0, steps)[1:]:
        t = ta + s * (tb - ta)
        g = gap(t)
        cross = ~found & (prev > 0) & (g <= 0)
        hi[cross] = t[cross]
        found |= cross
        lo = np.where(found, lo, t)
        prev = np.where(found, prev, g)
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        above = gap(mid) > 0
        lo = np.where(above, mid, lo)
        hi = np.where(above, hi, mid)
    return np.where(found, 0.5 * (lo + hi), np.nan).reshape(rays.shape[:-1])


def test_head_ray_cast_matches_the_vectorised_march(booth):
    from capture._synth_face import build_face
    from capture._synth_render import cast_head, rotation_matrix

    p = booth.session_parameters(1, 0)
    face = build_face(booth.identity(1), p["expression"])
    rot = rotation_matrix(p["yaw"], p["pitch"], p["roll"])
    centre = np.array([p["offset_m"][0], p["offset_m"][1], -p["distance_m"]])
    rays = booth._rays[::3, ::3]  # every third pixel keeps the reference quick
    ours = cast_head(rays, face, rot, centre)
    ref = _march_reference(rays, face, rot, centre)
    hit = np.isfinite(ref)
    assert hit.sum() > 3000
    assert np.mean(np.isfinite(ours) == hit) > 0.9995
    both = hit & np.isfinite(ours)
    # The same steps and bisections: the same t but where a sample's last bit flips a sign.
    assert np.mean(ours[both] == ref[both]) > 0.999
    np.testing.assert_allclose(ours[both], ref[both], rtol=1e-4)


def test_ellipsoid_windows_lose_no_pixel(booth):
    # Ellipsoids are intersected only in the pixel window of their bounding box.
    from capture._synth_render import ellipsoid_hit

    for centre, axes in (
        ((0.0, 0.0, -2.0), (0.06, 0.06, 0.06)),
        ((0.1, -0.25, -1.9), (0.23, 0.12, 0.12)),  # runs off the image's bottom and sides
        ((0.3, 0.2, -1.0), (0.05, 0.2, 0.05)),  # off-centre, near
        ((5.0, 0.0, -1.0), (0.1, 0.1, 0.1)),  # outside the field of view
    ):
        full = ellipsoid_hit(booth._rays, np.array(centre), np.array(axes)).reshape(-1)
        ours = booth._ellipsoid_hit(np.array(centre), np.array(axes))
        np.testing.assert_array_equal(ours, full)


def test_motion_warp_matches_cv2_remap_of_the_full_frame_maps(booth):
    from capture._synth_face import build_face
    from capture._synth_render import rotation_matrix

    p = booth.session_parameters(2, 0)
    face = build_face(booth.identity(2), p["expression"])
    rot = rotation_matrix(p["yaw"], p["pitch"], p["roll"])
    centre = np.array([p["offset_m"][0], p["offset_m"][1], -p["distance_m"]])
    scene = booth._scene(face, rot, centre, p["clothes_albedo"])
    shift = np.array([0.0021, -0.0013, 0.015])
    moved = booth._moved(scene, shift, p["distance_m"])
    # Reference: cv2.remap of the full-frame maps with the similarity's source maps.
    f, (cx, cy) = booth.rig.focal_px, booth.rig.principal_point
    d_new = p["distance_m"] - shift[2]
    scale = p["distance_m"] / d_new
    h, w = scene.shape
    cols, rows = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    mx = ((cols - cx - f * shift[0] / d_new) / scale + cx).astype(np.float32)
    my = ((rows - cy + f * shift[1] / d_new) / scale + cy).astype(np.float32)
    obj = cv2.remap(scene["object"].astype(np.uint8), mx, my, cv2.INTER_NEAREST) > 0
    np.testing.assert_array_equal(moved["object"], obj)

    def warp(a):
        return cv2.remap(np.float32(a), mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[
            obj
        ]

    np.testing.assert_allclose(moved.albedo, warp(scene["albedo"]), rtol=1e-6, atol=1e-7)
    normal = np.stack([warp(scene["normal"][..., i]) for i in range(3)], axis=-1)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)  # rims: 0
    np.testing.assert_allclose(moved.normal, normal, atol=1e-6)
    point = np.stack(
        [
            cv2.remap(np.float32(scene["point"][..., i]), mx, my, cv2.INTER_NEAREST)
            for i in range(3)
        ],
        axis=-1,
    )[obj]
    np.testing.assert_array_equal(moved.point, point.astype(np.float64) + shift)


def test_grid_normals_are_the_central_differences(booth):
    from capture._synth_face import NO_SURFACE, build_face

    grid = build_face(booth.identity(4))
    safe = np.where(grid.height > NO_SURFACE / 2, grid.height.astype(np.float64), np.nan)
    du = np.zeros_like(safe)
    dv = np.zeros_like(safe)
    du[:, 1:-1] = (safe[:, 2:] - safe[:, :-2]) / (2 * grid.step)
    dv[1:-1, :] = -(safe[2:, :] - safe[:-2, :]) / (2 * grid.step)
    n = np.stack([-du, -dv, np.ones_like(du)], axis=-1)
    n = np.nan_to_num(n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)
    assert grid.local_normals().tobytes() == n.tobytes()


def test_sensor_is_shot_and_read_noise_then_quantisation():
    from capture._synth_render import sensor

    rng = np.random.default_rng(8)
    signal = rng.uniform(-0.1, 1.2, (37, 53))
    out = sensor(
        signal, np.random.default_rng(9), bit_depth=12, full_well=15000.0, read_noise=0.0015
    )
    s = np.clip(signal, 0.0, None)
    z = np.random.default_rng(9).normal(size=signal.shape)
    noisy = s + z * np.sqrt(s / 15000.0 + 0.0015**2)
    expected = (np.rint(np.clip(noisy, 0.0, 1.0) * 4095.0) / 4095.0).astype(np.float32)
    assert out.dtype == np.float32 and out.tobytes() == expected.tobytes()
