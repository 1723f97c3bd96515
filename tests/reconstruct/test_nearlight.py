import numpy as np
import pytest

from reconstruct import NearLights, calibrate_sphere, ebps_normals
from tests.reconstruct._spheres import angles_deg

FOCAL = 1800.0
SIZE = 240
PP = ((SIZE - 1) / 2, (SIZE - 1) / 2)
RADIUS = 0.06
LIGHTS = np.array(
    [[-0.74, 0.56, 0.10], [0.66, 0.62, 0.04], [0.78, -0.47, 0.12], [-0.61, -0.53, 0.0]]
)


def _render(centre, gloss):
    """A sphere under near point lights, seen through a pinhole: frames, normals, depth."""
    cols, rows = np.meshgrid(np.arange(SIZE, dtype=float), np.arange(SIZE, dtype=float))
    rays = np.stack([(cols - PP[0]) / FOCAL, -(rows - PP[1]) / FOCAL, -np.ones_like(cols)], -1)
    c = np.asarray(centre, dtype=float)
    a = np.sum(rays**2, -1)
    b = np.sum(rays * c, -1)
    disc = b**2 - a * (c @ c - RADIUS**2)
    hit = disc > 0
    t = np.where(hit, (b - np.sqrt(np.where(hit, disc, 0))) / a, np.nan)
    point = rays * t[..., None]
    normal = (point - c) / RADIUS
    view = -point / np.linalg.norm(point, axis=-1, keepdims=True)
    frames = np.zeros((len(LIGHTS), SIZE, SIZE))
    for i, pos in enumerate(LIGHTS):
        to_l = pos - point
        r2 = np.sum(to_l**2, -1)
        lv = to_l / np.sqrt(r2)[..., None]
        nl = np.clip(np.sum(normal * lv, -1), 0, None)
        half = lv + view
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        cos2 = np.clip(np.sum(normal * half, -1), 1e-6, 1) ** 2
        lobe = np.exp(-(1 - cos2) / cos2 / 0.3**2) / (np.pi * 0.09 * cos2**2)
        nv = np.clip(np.sum(normal * view, -1), 1e-3, None)
        frames[i] = np.where(hit, (nl + gloss * lobe * nl / (4 * nv)) / r2, 0.0)
    normal[~hit] = np.nan
    return frames, normal, np.where(hit, t, np.nan), hit


@pytest.fixture(scope="module", params=[0.0, 0.3], ids=["lambert", "glossy"])
def scene(request):
    gloss = request.param
    frames, _, _, _ = _render((0.0, 0.0, -2.0), gloss)
    cal = calibrate_sphere(frames, focal=FOCAL, principal_point=PP, table_size=10000)
    near = NearLights.from_calibration(
        cal, LIGHTS, sphere_radius_m=RADIUS, focal=FOCAL, principal_point=PP
    )
    test = _render((0.05, -0.03, -1.75), gloss)
    return cal, near, test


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
