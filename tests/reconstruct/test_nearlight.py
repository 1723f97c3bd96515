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
