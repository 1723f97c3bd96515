"""Calibrated and uncalibrated photometric stereo on a rendered surface with known normals."""

import numpy as np
import pytest

import recognition


def _surface(n=41):
    r, c = np.mgrid[0:n, 0:n]
    x = (c - n // 2) / 15.0
    y = -(r - n // 2) / 15.0
    z = 15 * (1 - 0.4 * x**2 - 0.3 * y**2 + 0.1 * x * y + 0.1 * x**3)
    zx = np.gradient(z, axis=1)
    zy = -np.gradient(z, axis=0)
    normals = np.stack([-zx, -zy, np.ones_like(z)], axis=-1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    albedo = 0.5 + 0.3 * np.cos(3 * x) * np.sin(2 * y)
    return albedo, normals


_LIGHTS = np.array(
    [[0, 0, 1], [0.4, 0.2, 1], [-0.4, 0.3, 1], [0.1, -0.5, 1], [0.5, -0.3, 1], [-0.3, -0.3, 1],
     [0.2, 0.5, 1]], dtype=float,
)  # fmt: skip
_LIGHTS /= np.linalg.norm(_LIGHTS, axis=1, keepdims=True)


def _angles(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1, 1)))


def test_calibrated_recovers_normals_and_albedo_with_shadows_excluded():
    albedo, normals = _surface()
    lights = np.vstack(
        [_LIGHTS, [[0.95, 0.0, 0.3] / np.hypot(0.95, 0.3)]]
    )  # a grazing light shadows part of it
    images = np.stack(
        [recognition.render_point_light(albedo, normals, s, shadows="attached") for s in lights]
    )
    assert np.any(images[-1] == 0)
    a, n = recognition.photometric_stereo(images, lights)
    assert np.nanmax(_angles(n, normals)) < 1e-4
    np.testing.assert_allclose(a, albedo, atol=1e-6)
    # saturated pixels are excluded, not fitted
    sat = np.minimum(images * 2.0, 0.9)
    a2, n2 = recognition.photometric_stereo(sat, lights * 2.0, saturation=0.9)
    ok = np.isfinite(a2)
    assert 0.5 < ok.mean() < 1.0  # the brightest pixels lost too many images
    assert np.max(_angles(n2[ok], normals[ok])) < 1e-4


def test_calibrated_marks_underdetermined_pixels_nan():
    albedo, normals = _surface(21)
    images = np.stack(
        [
            recognition.render_point_light(albedo, normals, s, shadows="attached")
            for s in _LIGHTS[:3]
        ]
    )
    mask = np.ones(albedo.shape, bool)
    mask[:3] = False
    a, n = recognition.photometric_stereo(images, _LIGHTS[:3], mask)
    assert np.all(np.isnan(n[:3])) and np.all(np.isfinite(n[3:]))
    with pytest.raises(ValueError, match="lights must have shape"):
        recognition.photometric_stereo(images, _LIGHTS)
    with pytest.raises(ValueError, match="at least 3 images"):
        recognition.photometric_stereo(images[:2], _LIGHTS[:2])


def test_uncalibrated_recovers_the_surface_up_to_a_gbr():
    albedo, normals = _surface()
    b_true = albedo[..., None] * normals
    images = np.stack(
        [recognition.render_point_light(albedo, normals, s, shadows="attached") for s in _LIGHTS]
    )
    b_star, s_star = recognition.rank3_factorisation(images)
    lit = images.reshape(7, -1).T > 0  # the clamped (attached-shadow) pixels are missing data
    fit = b_star.reshape(-1, 3) @ s_star.T
    np.testing.assert_allclose(fit[lit], images.reshape(7, -1).T[lit], atol=1e-6)
    _, resid_star = recognition.fit_gbr(b_star, b_true)
    assert resid_star > 0.1  # a general 3x3 ambiguity is not a GBR
    b, lights = recognition.uncalibrated_photometric_stereo(images)
    g, resid = recognition.fit_gbr(b, b_true)
    assert resid < 0.01  # integrability leaves only the GBR ambiguity (finite differences)
    fit = b.reshape(-1, 3) @ lights.T
    np.testing.assert_allclose(fit[lit], images.reshape(7, -1).T[lit], atol=1e-6)
    # a GBR-transformed truth is still integrable: the transform found maps it back to a GBR
    bt = b_true @ recognition.gbr(0.3, -0.2, 0.7)
    big_a = recognition.integrability_transform(bt)
    _, resid_t = recognition.fit_gbr(bt @ big_a, b_true)
    assert resid_t < 0.01


def test_gbr_and_fit_gbr_round_trip():
    albedo, normals = _surface(21)
    b = albedo[..., None] * normals
    g = recognition.gbr(0.2, -0.1, 1.5)
    g_fit, resid = recognition.fit_gbr(b, b @ g)
    np.testing.assert_allclose(g_fit, g, atol=1e-10)
    assert resid < 1e-10
    with pytest.raises(ValueError, match="lam must be non-zero"):
        recognition.gbr(0, 0, 0)


def _paraboloid(n=31):
    """Height z = 20 - (x^2 + y^2) / 40 in pixel units and its analytic normals."""
    r, c = np.mgrid[0:n, 0:n].astype(float)
    x, y = c - n // 2, -(r - n // 2)
    z = 20 - (x**2 + y**2) / 40
    normals = np.stack([x / 20, y / 20, np.ones_like(z)], axis=-1)
    return z, normals / np.linalg.norm(normals, axis=-1, keepdims=True)


def test_height_normals_match_the_analytic_paraboloid():
    z, truth = _paraboloid()
    n = recognition.height_normals(z)
    # central differences are exact on a quadratic; one-sided borders are off by a little
    np.testing.assert_allclose(n[1:-1, 1:-1], truth[1:-1, 1:-1], atol=1e-12)
    assert np.median(_angles(n, truth)) < 1e-6 and _angles(n, truth).max() < 2.0
    hole = z.copy()
    hole[10, 10] = np.nan
    nh = recognition.height_normals(hole)
    assert np.isnan(nh[10, 10]).all() and np.isnan(nh[10, 11]).all()  # no made-up value
    assert np.isfinite(nh[20, 20]).all()
    with pytest.raises(ValueError, match="height must be a 2-D array"):
        recognition.height_normals(np.zeros(5))


def test_fit_albedo_recovers_the_albedo_of_known_normals():
    albedo, normals = _surface()
    imgs = np.stack(
        [recognition.render_point_light(albedo, normals, s, shadows="attached") for s in _LIGHTS]
    )
    fitted = recognition.fit_albedo(imgs, _LIGHTS, normals)
    np.testing.assert_allclose(fitted, albedo, rtol=1e-10)
    # a uniform gain of the lights divides the albedo by it
    np.testing.assert_allclose(
        recognition.fit_albedo(imgs, 2 * _LIGHTS, normals), albedo / 2, rtol=1e-10
    )
    holes = normals.copy()
    holes[3, 4] = np.nan
    assert np.isnan(recognition.fit_albedo(imgs, _LIGHTS, holes)[3, 4])
    with pytest.raises(ValueError, match="normals must have shape"):
        recognition.fit_albedo(imgs, _LIGHTS, normals[:-1])
