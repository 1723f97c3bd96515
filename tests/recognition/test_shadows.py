"""The cast-shadow tracer against analytic shadows of a step and a hemisphere."""

import numpy as np
import pytest

from recognition import cast_shadows, render_point_light


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("method", ["numpy", "numba"])
@pytest.mark.parametrize("elev_deg", [20.0, 35.0, 60.0])
def test_step_shadow_length_matches_geometry(method, elev_deg):
    # ground at height 0 left of column 40, a wall of height D from there on; the light
    # comes from the image's right (x > 0), so the ground left of the wall is shadowed
    # over a length D / tan(elevation) measured from the wall
    H, W, c0, D = 8, 60, 40, 10.0
    height = np.zeros((H, W))
    height[:, c0:] = D
    e = np.deg2rad(elev_deg)
    s = _unit([np.cos(e), 0.0, np.sin(e)])
    shadow = cast_shadows(height, s, method=method, tolerance=1e-6)
    cols = np.arange(W)
    expected = (cols < c0) & (c0 - cols < D / np.tan(e))
    # bilinear sampling straddles the wall's edge: one column of slack at the boundaries
    edge = np.abs((c0 - cols) - D / np.tan(e)) < 1.01
    for r in range(H):
        assert np.array_equal(shadow[r, ~edge], expected[~edge])
    assert not shadow[:, c0:].any()  # the wall's top sees the light
    # light from the other side: nothing on the ground is shadowed by the wall
    other = cast_shadows(height, _unit([-np.cos(e), 0.0, np.sin(e)]), method=method)
    assert not other[:, : c0 - 1].any()


def _hemisphere(n=81, radius=25.0):
    r, c = np.mgrid[0:n, 0:n]
    x = c - n // 2
    y = -(r - n // 2)
    rho2 = x**2 + y**2
    height = np.sqrt(np.maximum(radius**2 - rho2, 0.0))
    return x, y, height, radius


@pytest.mark.parametrize("method", ["numpy", "numba"])
@pytest.mark.parametrize("light", [(1.0, 0.5, 1.0), (-0.3, -1.0, 0.6), (0.2, 0.1, 1.0)])
def test_hemisphere_on_plane_shadow_matches_ray_sphere_intersection(method, light):
    x, y, height, radius = _hemisphere()
    s = _unit(light)
    shadow = cast_shadows(height, s, method=method)
    # analytic: a ground point p is shadowed when p + t s (t > 0) meets the sphere
    ground = x**2 + y**2 > radius**2
    ws = x * s[0] + y * s[1]
    disc = ws**2 - (x**2 + y**2 - radius**2)
    t_far = -ws + np.sqrt(np.maximum(disc, 0.0))
    expected = ground & (disc > 0) & (t_far > 0)
    # exclude the one-pixel rim of the analytic shadow and the sphere's outline
    dist_to_line = np.sqrt(np.maximum(x**2 + y**2 - ws**2, 0.0))
    firm = (np.abs(dist_to_line - radius) > 1.5) & (np.abs(np.hypot(x, y) - radius) > 1.5)
    assert np.array_equal(shadow[ground & firm], expected[ground & firm])
    # on the sphere a cast shadow only happens where the normal faces away (attached)
    on = (~ground) & firm
    nz = height / radius
    ndots = (x * s[0] + y * s[1]) / radius + nz * s[2]
    assert not np.any(shadow[on & (ndots > 0.1)])
    if expected[ground & firm].any():
        assert shadow[ground & firm].sum() > 0


def test_numba_and_numpy_agree_on_a_rough_surface():
    rng = np.random.default_rng(1)
    height = np.cumsum(rng.normal(size=(30, 40)), axis=1)
    height[5:9, 10:14] = np.nan
    for s in ([0.5, 0.2, 0.6], [-0.1, 0.9, 0.3], [0.0, 0.0, 1.0]):
        a = cast_shadows(height, s, method="numpy", height_scale=0.6)
        b = cast_shadows(height, s, method="numba", height_scale=0.6)
        assert np.array_equal(a, b)
        assert not a[5:9, 10:14].any()


def test_overhead_light_casts_no_shadow():
    _, _, height, _ = _hemisphere(31, 10.0)
    assert not cast_shadows(height, [0, 0, 1]).any()


def test_render_point_light_shadows_and_errors():
    x, y, height, radius = _hemisphere(41, 12.0)
    inside = x**2 + y**2 < radius**2
    n = np.zeros(height.shape + (3,))
    n[..., 2] = 1.0
    n[inside, 0] = x[inside] / radius
    n[inside, 1] = y[inside] / radius
    n[inside, 2] = height[inside] / radius
    albedo = np.full(height.shape, 0.5)
    s = _unit([1.0, 0.0, 0.5])
    att = render_point_light(albedo, n, s, shadows="attached")
    cast = render_point_light(albedo, n, s, height)
    expected = 0.5 * np.maximum(n @ s, 0.0)
    np.testing.assert_allclose(att, expected, atol=1e-12)
    assert np.all(cast <= att + 1e-12)
    assert np.sum(cast < att) > 10  # the ground left of the sphere is darkened
    with pytest.raises(ValueError, match="height is required"):
        render_point_light(albedo, n, s)
    with pytest.raises(ValueError, match="shadows must be one of"):
        render_point_light(albedo, n, s, height, shadows="soft")
    with pytest.raises(ValueError, match="light must have shape"):
        cast_shadows(height, [1.0, 0.0])
    with pytest.raises(ValueError, match="method must be one of"):
        cast_shadows(height, s, method="cuda")
