"""Illumination cones on rendered convex Lambertian objects with known geometry."""

import numpy as np
import pytest

import recognition


def _ellipsoid(n=33, a=14.0, b=12.0, c=10.0, tex=0.0):
    """Albedo, normals and height of a convex ellipsoid cap filling a disc of the image."""
    r, col = np.mgrid[0:n, 0:n]
    x = (col - n // 2) / a
    y = -(r - n // 2) / b
    inside = x**2 + y**2 < 0.9
    z = np.sqrt(np.maximum(1 - x**2 - y**2, 1e-9))
    normals = np.stack([x / a, y / b, z / c], axis=-1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    normals[~inside] = np.nan
    height = np.where(inside, c * z, np.nan)
    albedo = 0.6 + tex * np.sin(5 * x) * np.cos(4 * y)
    return albedo, normals, height, inside


def test_sphere_directions_are_unit_and_uniform():
    d = recognition.sphere_directions(500)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    np.testing.assert_allclose(d.mean(axis=0), 0.0, atol=0.01)  # balanced over the sphere
    h = recognition.sphere_directions(200, hemisphere=True)
    assert np.all(h[:, 2] > 0)
    with pytest.raises(ValueError, match="n must be a positive integer"):
        recognition.sphere_directions(0)


def _two_objects(n_rays):
    """Two textured ellipsoids on a shared mask and their attached-shadow cones (all rays)."""
    alb_a, n_a, h_a, m_a = _ellipsoid(tex=0.3)
    alb_b, n_b, h_b, m_b = _ellipsoid(a=9.0, b=15.0, c=6.0, tex=-0.3)
    mask = m_a & m_b
    ta = recognition.cone_template(
        alb_a, n_a, h_a, mask, n_rays=n_rays, dims=None, shadows="attached"
    )
    tb = recognition.cone_template(
        alb_b, n_b, h_b, mask, n_rays=n_rays, dims=None, shadows="attached"
    )
    return alb_a, n_a, mask, ta, tb


def test_single_light_images_lie_in_their_own_cone_only():
    alb_a, n_a, mask, ta, tb = _two_objects(300)
    lights = recognition.random_light_directions(12, seed=3, max_angle=80)
    imgs_a = np.stack(
        [
            recognition.render_point_light(alb_a, n_a, s, mask=mask, shadows="attached")
            for s in lights
        ]
    )
    imgs_a = np.nan_to_num(imgs_a)
    d_own = recognition.cone_distance(ta, imgs_a)
    d_other = recognition.cone_distance(tb, imgs_a)
    assert np.all(d_own < 0.04)  # 300 sampled rays: the rest is the sampling of the sphere
    assert np.all(d_other > 3 * d_own.max())
    # an image under one of the sampled directions, and any positive mix, is exactly inside
    rays, dirs = recognition.extreme_rays(alb_a, n_a, mask=mask, n_rays=300, shadows="attached")
    exact = 2.0 * rays[7] + 0.5 * rays[123]
    assert recognition.cone_distance(ta, np.nan_to_num(exact))[0] < 1e-6
    # the matcher picks the right object
    m = recognition.ConeMatcher("cone").fit([ta, tb], ["a", "b"])
    assert list(m.predict(imgs_a)) == ["a"] * len(imgs_a)
    assert m.decision_function(imgs_a).shape == (len(imgs_a), 2)


def test_nnls_distance_bounds():
    alb, n, h, m = _ellipsoid(tex=0.2)
    t_all = recognition.cone_template(alb, n, h, m, n_rays=80, dims=None, shadows="cast")
    rng = np.random.default_rng(0)
    probes = rng.uniform(0, 1, size=(6,) + m.shape) + np.nan_to_num(
        recognition.render_point_light(alb, n, [0.3, 0.2, 1.0], h, m)
    )
    probes[1] *= -1  # a negative image: the cone only reaches it at the origin
    d_cone = recognition.cone_distance(t_all, probes)
    d_span = recognition.subspace_distance(t_all, probes)
    # cone within its span: distance to the cone >= distance to the span; <= |x| (a = 0)
    assert np.all(d_cone >= d_span - 1e-9)
    assert np.all(d_cone <= 1 + 1e-9)
    np.testing.assert_allclose(d_cone[1], 1.0, atol=1e-9)
    # subspace distances decrease with the dimension and reach the span distance
    prev = np.full(len(probes), np.inf)
    for k in (3, 9, 11, 30):
        tk = recognition.ConeTemplate(t_all.rays, t_all.basis[:, :k], t_all.mask)
        dk = recognition.subspace_distance(tk, probes)
        assert np.all(dk <= prev + 1e-9)
        assert np.all(dk >= d_span - 1e-9)
        prev = dk
    # a 1-D cone: the distance has a closed form
    ray = np.nan_to_num(
        recognition.render_point_light(alb, n, [0, 0, 1], mask=m, shadows="attached")
    )
    t1 = recognition.cone_template_from_rays(ray[None], m, dims=1)
    x = probes[0]
    xv, rv = x[m] / np.linalg.norm(x[m]), ray[m]
    c = max(xv @ rv, 0) / (rv @ rv)
    np.testing.assert_allclose(
        recognition.cone_distance(t1, x)[0], np.linalg.norm(xv - c * rv), rtol=1e-6
    )


def test_translation_search_undoes_a_misregistered_probe():
    alb_a, n_a, mask, ta, tb = _two_objects(80)
    rays, _ = recognition.extreme_rays(alb_a, n_a, mask=mask, n_rays=80, shadows="attached")
    exact = np.nan_to_num(2.0 * rays[7] + 0.5 * rays[23])  # inside cone a, zero outside
    # one pixel down and one to the left, two pixels right: the face stays off the border
    probes = np.stack([np.roll(exact, (1, -1), axis=(0, 1)), np.roll(exact, 2, axis=1)])
    for kw in ({}, {"loss": "huber", "noise_floor": 0.01}):
        plain = recognition.ConeMatcher("cone", **kw).fit([ta, tb]).distances(probes)
        one = recognition.ConeMatcher("cone", max_shift=1, **kw).fit([ta, tb]).distances(probes)
        two = recognition.ConeMatcher("cone", max_shift=2, **kw).fit([ta, tb]).distances(probes)
        assert np.all(plain[:, 0] > 0.05)  # misregistered, the probe leaves its cone
        assert one[0, 0] < 1e-6 and one[1, 0] > 1e-3  # one pixel undoes only the first
        assert np.all(two[:, 0] < 1e-6)
        assert np.all(one <= plain) and np.all(two <= one)  # the search only lowers
        assert np.all(two[:, 1] > 0.05)  # and the other object stays out
    # with a shortlist of one, only the nearest template is searched
    near = recognition.ConeMatcher("cone", max_shift=2, shift_shortlist=1).fit([ta, tb])
    d, d0 = near.distances(probes), recognition.ConeMatcher("cone").fit([ta, tb]).distances(probes)
    first = np.argmin(d0, axis=1)
    for i, j in enumerate(first):
        assert d[i, 1 - j] == d0[i, 1 - j]
    # translations made by the caller replace the whole-pixel search
    given = np.stack([np.roll(probes, (-1, 1), axis=(1, 2)), np.roll(probes, -2, axis=2)])
    m = recognition.ConeMatcher("cone").fit([ta, tb])
    d = m.distances(probes, translations=given)
    assert np.all(d[:, 0] < 1e-6) and np.all(d <= d0)
    assert list(m.predict(probes, translations=given)) == [0, 0]
    with pytest.raises(ValueError, match="translations must have shape"):
        m.distances(probes, translations=given[:, :1])
    for bad in ({"max_shift": -1}, {"max_shift": 0.5}, {"shift_shortlist": 0}):
        name = next(iter(bad))
        with pytest.raises(ValueError, match=f"{name} must be an integer"):
            recognition.ConeMatcher("cone", **bad).fit([ta, tb])


def test_cast_shadows_change_rays_only_where_shadowed():
    alb, n, h, m = _ellipsoid()
    bump = np.where(m, h, np.nan)
    bump[10:14, 15:18] += 6.0  # a block on the surface casts a shadow
    att, dirs = recognition.extreme_rays(alb, n, bump, m, n_rays=40, shadows="attached")
    cast, _ = recognition.extreme_rays(alb, n, bump, m, n_rays=40, shadows="cast")
    assert np.all(cast[:, m] <= att[:, m] + 1e-12)
    assert np.any(cast[:, m] < att[:, m])
    assert np.all(np.isnan(cast[:, ~m]))
    assert dirs.shape == (40, 3)


def test_templates_check_their_inputs():
    alb, n, h, m = _ellipsoid()
    with pytest.raises(ValueError, match="height is required"):
        recognition.cone_template(alb, n, None, m, shadows="cast")
    with pytest.raises(ValueError, match="shadows must be one of"):
        recognition.cone_template(alb, n, h, m, shadows="soft")
    with pytest.raises(ValueError, match="dims must be a positive integer"):
        recognition.cone_template(alb, n, h, m, dims=0)
    t = recognition.cone_template(alb, n, h, m, n_rays=20, dims=5)
    assert t.dims == 5 and t.shape == m.shape and t.rays.dtype == np.float32
    with pytest.raises(ValueError, match="images must have shape"):
        recognition.cone_distance(t, np.zeros((3, 4)))
    with pytest.raises(ValueError, match="method must be one of"):
        recognition.ConeMatcher("knn").fit([t])
    with pytest.raises(ValueError, match="not fitted"):
        recognition.ConeMatcher().predict(np.zeros(m.shape))


def test_robust_distance_bounds_and_highlights():
    alb_a, n_a, h_a, m_a = _ellipsoid(tex=0.3)
    alb_b, n_b, h_b, m_b = _ellipsoid(a=9.0, b=15.0, c=6.0, tex=-0.3)
    mask = m_a & m_b
    ta = recognition.cone_template(alb_a, n_a, h_a, mask, n_rays=200, dims=None, shadows="attached")
    tb = recognition.cone_template(alb_b, n_b, h_b, mask, n_rays=200, dims=None, shadows="attached")
    lights = recognition.random_light_directions(6, seed=5, max_angle=75)
    imgs = np.nan_to_num(
        np.stack(
            [
                recognition.render_point_light(alb_a, n_a, s, mask=mask, shadows="attached")
                for s in lights
            ]
        )
    )
    rng = np.random.default_rng(1)
    noisy = imgs + rng.uniform(0, 0.2, size=imgs.shape) * mask
    d_l2 = recognition.cone_distance(ta, noisy)
    for scale in ("mad", "rms"):
        d_hub = recognition.robust_cone_distance(ta, noisy, threshold=0.5, scale=scale)
        assert np.all(d_hub <= d_l2 + 1e-12)  # IRLS starts at the L2 fit, only lowers the loss
        # with "mad" half the residuals lie beyond 0.67 c and count linearly; with "rms"
        # (c = half the probe's RMS) the small noise stays quadratic
        assert np.all(d_hub < 0.95 * d_l2) if scale == "mad" else np.allclose(d_hub, d_l2)
    np.testing.assert_allclose(
        recognition.robust_cone_distance(ta, noisy, n_iter=0, threshold=1e9), d_l2
    )
    # specular highlights: a few saturated pixels on each image
    spec = imgs.copy()
    rows, cols = np.nonzero(mask)
    for k in range(len(spec)):
        pick = rng.choice(rows.size, size=12, replace=False)
        spec[k, rows[pick], cols[pick]] = 3 * spec[k].max()
    own_l2, own_hub = (
        recognition.cone_distance(ta, spec),
        recognition.robust_cone_distance(ta, spec, threshold=0.5),
    )
    other_l2, other_hub = (
        recognition.cone_distance(tb, spec),
        recognition.robust_cone_distance(tb, spec, threshold=0.5),
    )
    assert np.all(own_hub < 0.7 * own_l2)  # the highlights count linearly, not squared
    assert np.all(other_hub / own_hub > other_l2 / own_l2)  # and separate the objects better
    m = recognition.ConeMatcher("cone", loss="huber", threshold=0.5).fit([ta, tb], ["a", "b"])
    assert list(m.predict(spec)) == ["a"] * len(spec)
    full = m.distances(spec)
    short = (
        recognition.ConeMatcher("cone", loss="huber", threshold=0.5, shortlist=1)
        .fit([ta, tb])
        .distances(spec)
    )
    np.testing.assert_allclose(short[:, 0], full[:, 0])  # the nearest gets the robust distance
    np.testing.assert_allclose(short[:, 1], recognition.cone_distance(tb, spec))  # the rest keep L2
    fit, coef, dist = recognition.cone_projection(ta, spec[0], loss="huber", threshold=0.5)
    np.testing.assert_allclose(dist, own_hub[0])
    assert np.all(coef >= 0) and fit.shape == mask.shape and np.isnan(fit[~mask]).all()
    # the robust fit follows the image where there are no highlights
    clean = spec[0] == imgs[0]
    err = np.abs(fit - imgs[0])[mask & clean]
    assert np.median(err) < 0.02 * imgs[0].max()


def test_robust_options_are_checked():
    alb, n, h, m = _ellipsoid()
    t = recognition.cone_template(alb, n, h, m, n_rays=20, dims=5, shadows="attached")
    with pytest.raises(ValueError, match="threshold must be a positive number"):
        recognition.robust_cone_distance(t, np.zeros(m.shape), threshold=0)
    with pytest.raises(ValueError, match="n_iter must be a non-negative integer"):
        recognition.robust_cone_distance(t, np.zeros(m.shape), n_iter=-1)
    with pytest.raises(ValueError, match="scale must be one of"):
        recognition.robust_cone_distance(t, np.zeros(m.shape), scale="std")
    with pytest.raises(ValueError, match="loss must be one of"):
        recognition.ConeMatcher("cone", loss="l1").fit([t])
    with pytest.raises(ValueError, match='needs method="cone"'):
        recognition.ConeMatcher("subspace", loss="huber").fit([t])
    with pytest.raises(ValueError, match="shortlist must be a positive integer"):
        recognition.ConeMatcher("cone", loss="huber", shortlist=0).fit([t])
    with pytest.raises(ValueError, match="loss must be one of"):
        recognition.cone_projection(t, np.zeros(m.shape), loss="l1")
