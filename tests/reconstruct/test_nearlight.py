import numpy as np
import pytest

from reconstruct import NearLights, ebps_normals
from tests.reconstruct._nearlight_scene import FOCAL, LIGHTS, PP
from tests.reconstruct._spheres import angles_deg


def test_sphere_is_placed_from_its_outline(scene):
    _, near, _ = scene
    np.testing.assert_allclose(near.sphere_centre, [0, 0, -2.0], atol=0.01)


def test_near_light_correction_beats_the_plain_lookup(scene):
    cal, near, (frames, truth, depth, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    plain = ebps_normals(frames, cal, mask=region)
    exact_depth = ebps_normals(frames, cal, mask=region, near_lights=near, depth=depth)
    plane = ebps_normals(frames, cal, mask=region, near_lights=near, depth=1.75)
    ok = plain.valid & exact_depth.valid & plane.valid
    e_plain = angles_deg(plain.normals[ok], truth[ok]).mean()
    e_exact = angles_deg(exact_depth.normals[ok], truth[ok]).mean()
    e_plane = angles_deg(plane.normals[ok], truth[ok]).mean()
    assert e_plain > 1.0  # the calibration's geometry does not hold here
    assert e_exact < 0.3 * e_plain
    assert e_plane < 0.6 * e_plain  # a plane at the sphere's distance already helps
    # albedo is corrected for the falloff: the test sphere is closer, same paint
    np.testing.assert_allclose(np.median(exact_depth.albedo[ok]), 1.0, rtol=0.03)


def test_kernel_agrees_with_numpy_reference(scene):
    cal, near, (frames, truth, depth, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    fast = ebps_normals(
        frames, cal, mask=region, near_lights=near, depth=depth, method="grid-exact"
    )
    ref = ebps_normals(
        frames, cal, mask=region, near_lights=near, depth=depth, method="brute",
        implementation="numpy",
    )  # fmt: skip
    np.testing.assert_array_equal(fast.valid, ref.valid)
    d = angles_deg(fast.normals[fast.valid], ref.normals[ref.valid])
    assert np.percentile(d, 99) < 0.05 and d.max() < 0.5


def test_near_light_arguments_are_checked(scene):
    cal, near, (frames, _, depth, hit) = scene
    with pytest.raises(ValueError, match="near_lights needs depth"):
        ebps_normals(frames, cal, near_lights=near)
    with pytest.raises(ValueError, match="depth is only used with near_lights"):
        ebps_normals(frames, cal, depth=2.0)
    with pytest.raises(ValueError, match=r"depth must be a number or have shape \(240, 240\)"):
        ebps_normals(frames, cal, near_lights=near, depth=np.ones((3, 3)))
    with pytest.raises(ValueError, match="depth must be finite and positive inside the mask"):
        ebps_normals(frames, cal, near_lights=near, depth=depth)  # NaN off the sphere
    with pytest.raises(ValueError, match="near_lights needs refine='affine'"):
        ebps_normals(frames, cal, near_lights=near, depth=2.0, refine="none")
    with pytest.raises(ValueError, match="sphere_radius must be positive"):
        NearLights(LIGHTS, np.zeros(3), 0.0, FOCAL, PP)
    with pytest.raises(ValueError, match="near_lights must place 4 lights"):
        ebps_normals(frames, cal, near_lights=NearLights(LIGHTS[:3], np.zeros(3), 0.06, 1.0, PP),
                     depth=2.0)  # fmt: skip


def test_near_mask_corrects_only_its_pixels(scene):
    cal, near, (frames, truth, depth, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    rows = np.arange(frames.shape[1])[:, None]
    left = region & (np.arange(frames.shape[2])[None, :] < 120) & (rows >= 0)
    exact = {"mask": region, "method": "grid-exact"}
    part = ebps_normals(frames, cal, near_lights=near, depth=depth, near_mask=left, **exact)
    far = ebps_normals(frames, cal, **exact)
    whole = ebps_normals(frames, cal, near_lights=near, depth=depth, **exact)
    right = region & ~left
    # outside the near mask: the far-light look-up, bit for bit
    np.testing.assert_array_equal(part.normals[right], far.normals[right])
    np.testing.assert_array_equal(part.residual[right], far.residual[right])
    # inside: the correction, as if it applied everywhere
    np.testing.assert_array_equal(part.normals[left], whole.normals[left])
    ref = ebps_normals(
        frames, cal, mask=region, near_lights=near, depth=depth, near_mask=left,
        method="brute", implementation="numpy",
    )  # fmt: skip
    ok = part.valid & ref.valid
    d = angles_deg(part.normals[ok], ref.normals[ok])
    assert np.percentile(d, 99) < 0.05
    e_part = angles_deg(part.normals[left & ok], truth[left & ok]).mean()
    e_far = angles_deg(far.normals[left & ok], truth[left & ok]).mean()
    assert e_part < 0.5 * e_far
    # depth only has to be valid where the correction applies
    with pytest.raises(ValueError, match="depth must be finite and positive inside the mask"):
        ebps_normals(frames, cal, near_lights=near, depth=depth, near_mask=hit | ~hit)


def test_fully_valid_runs_agree_with_the_reference(scene):
    # a square inside the sphere: every pixel of a run is valid, so the kernel takes its
    # branch-free path for the correction and the step
    cal, near, (frames, truth, depth, hit) = scene
    rows, cols = np.nonzero(hit)
    half = int(0.6 * np.sqrt(hit.sum() / np.pi))  # inside the outline: 0.6 < 1 / sqrt(2)
    rc, cc = int(rows.mean()), int(cols.mean())
    r0, r1, c0, c1 = rc - half, rc + half, cc - half, cc + half
    sub = (slice(None), slice(r0, r1), slice(c0, c1))
    lights = NearLights(
        near.positions, near.sphere_centre, near.sphere_radius, near.focal,
        (near.principal_point[0] - c0, near.principal_point[1] - r0),
    )  # fmt: skip
    z = depth[r0:r1, c0:c1]
    exact = ebps_normals(frames[sub], cal, near_lights=lights, depth=z, method="grid-exact")
    assert exact.valid.all()
    ref = ebps_normals(
        frames[sub], cal, near_lights=lights, depth=z, method="brute", implementation="numpy"
    )
    d = angles_deg(exact.normals.reshape(-1, 3), ref.normals.reshape(-1, 3))
    assert np.percentile(d, 99) < 0.05 and d.max() < 0.5
    # the seeded start: one round from the chart cell's entry, a little worse than from the
    # exact nearest entry (the correction moves the signature a few entries away)
    seeded = ebps_normals(frames[sub], cal, near_lights=lights, depth=z)
    gt = truth[r0:r1, c0:c1].reshape(-1, 3)
    e_seeded = angles_deg(seeded.normals.reshape(-1, 3), gt).mean()
    e_exact = angles_deg(exact.normals.reshape(-1, 3), gt).mean()
    assert e_exact < 1.0 and e_seeded < e_exact + 0.15


def test_float32_frames_are_computed_in_float32_to_its_rounding(scene):
    # float32 frames take the kernels' float32 path (8-pixel vectors, float32 records):
    # the same look-up as float64 frames but for rounding, far and near, and the
    # distance scan likewise
    cal, near, (frames, truth, depth, hit) = scene
    region = hit & (truth[..., 2] > 0.3)
    left = region & (np.arange(frames.shape[2])[None, :] < 120)
    f64 = frames.astype(np.float64)
    f32 = frames.astype(np.float32)
    z = float(np.median(depth[region]))
    for kwargs in ({}, {"near_lights": near, "depth": z, "near_mask": left}):
        a = ebps_normals(f64, cal, mask=region, **kwargs)
        b = ebps_normals(f32, cal, mask=region, dark_threshold=a.dark_threshold, **kwargs)
        assert b.normals.dtype == np.float32 and a.normals.dtype == np.float64
        np.testing.assert_array_equal(a.valid, b.valid)
        d = angles_deg(a.normals[a.valid], b.normals[a.valid].astype(np.float64))
        # measured: at most 5e-5 deg, albedo 1.2e-6 relative, residual 1.3e-7 (median 6e-3)
        assert np.percentile(d, 99) < 1e-4 and d.max() < 1e-3
        np.testing.assert_allclose(b.albedo[a.valid], a.albedo[a.valid], rtol=1e-5)
        np.testing.assert_allclose(b.residual[a.valid], a.residual[a.valid], rtol=0, atol=1e-6)
    args = {"dark": a.dark_threshold, "min_lit": 3, "near": near.kernel_params(None), "rounds": 2}
    depths = [1.6, 1.75, 1.9]
    r64 = cal.table.median_residuals(f64, region, depths, **args)
    r32 = cal.table.median_residuals(f32, region, depths, **args)
    np.testing.assert_allclose(r32, r64, rtol=1e-3)
