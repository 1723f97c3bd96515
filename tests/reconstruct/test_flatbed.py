"""Flatbed normals, mean curvature and integrability against analytic surfaces."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import flatbed_lights, flatbed_normals, integrability, mean_curvature

ROT = np.array([0.0, 91.3, 178.6, 271.2])  # turns as a real clamp gives them


def _normals_from_gradient(gx, gy):
    nz = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    return np.stack([-gx * nz, -gy * nz, nz], axis=-1)


def _render(normals, albedo, rotations, alpha, azimuth=90.0):
    lights = flatbed_lights(rotations, alpha_deg=alpha, light_azimuth_deg=azimuth)
    return albedo[None] * np.maximum(np.einsum("kc,hwc->khw", lights, normals), 0.0)


def _grid(n=81):
    rows, cols = np.mgrid[0:n, 0:n].astype(float)
    c = (n - 1) / 2.0
    return cols - c, -(rows - c)  # x right, y up


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def _dimple(R=30.0, n=81):
    """A hemispherical dimple of radius R sunk into a plane; normals, inside mask."""
    x, y = _grid(n)
    r2 = x * x + y * y
    inside = r2 < (0.97 * R) ** 2
    s = np.sqrt(np.maximum(R * R - r2, 1e-9))
    # z = -sqrt(R^2 - r^2): dz/dx = x / s
    gx = np.where(inside, x / s, 0.0)
    gy = np.where(inside, y / s, 0.0)
    return _normals_from_gradient(gx, gy), inside, x, y


def test_lights_turn_against_the_clamp():
    lights = flatbed_lights([0.0, 90.0], alpha_deg=30.0, light_azimuth_deg=90.0)
    np.testing.assert_allclose(np.linalg.norm(lights, axis=1), 1.0)
    # lamp from the top (+y); turning the object by +90 (ccw) brings the lamp to its +x side
    np.testing.assert_allclose(lights[0], [0.0, np.cos(np.pi / 6), 0.5], atol=1e-12)
    np.testing.assert_allclose(lights[1], [np.cos(np.pi / 6), 0.0, 0.5], atol=1e-12)


def test_tilted_plane_gives_its_normal_albedo_and_zero_curvature():
    x, _ = _grid(41)
    gx = np.full(x.shape, 0.21)
    gy = np.full(x.shape, -0.13)
    n_true = _normals_from_gradient(gx, gy)
    albedo = np.full(x.shape, 0.7)
    scans = _render(n_true, albedo, ROT, alpha=40.0)
    fit = flatbed_normals(scans, ROT, alpha_deg=40.0)
    assert _angle_deg(fit.normals, n_true).max() < 1e-4
    np.testing.assert_allclose(fit.albedo, 0.7, rtol=1e-9)
    np.testing.assert_allclose(fit.slopes[..., 0], 0.21, atol=1e-9)
    np.testing.assert_allclose(fit.slopes[..., 1], -0.13, atol=1e-9)
    assert np.nanmax(fit.residual) < 1e-9
    H = mean_curvature(fit.normals)
    assert np.all(np.isnan(H[0])) and np.all(np.isnan(H[:, -1]))  # no centred difference
    assert np.nanmax(np.abs(H)) < 1e-9
    assert np.nanmax(np.abs(integrability(fit.normals))) < 1e-9


def test_hemispherical_dimple_normals_and_curvature():
    R = 30.0
    n_true, inside, x, y = _dimple(R)
    albedo = 0.5 + 0.2 * np.cos(x / 9.0)  # albedo texture must not leak into the normals
    scans = _render(n_true, albedo, ROT, alpha=60.0)
    fit = flatbed_normals(scans, ROT, alpha_deg=60.0)
    ok = np.all(np.einsum("kc,hwc->khw", fit.lights, n_true) > 0, axis=0)  # no attached shadow
    assert ok[inside].mean() > 0.5
    assert _angle_deg(fit.normals, n_true)[ok].max() < 1e-4
    np.testing.assert_allclose(fit.albedo[ok], albedo[ok], rtol=1e-9)

    H = mean_curvature(n_true)
    core = (x * x + y * y) < (0.8 * R) ** 2
    # a dimple (concave toward the sensor) has H = -1/R
    np.testing.assert_allclose(H[core], -1.0 / R, rtol=0.03)
    flat = (x * x + y * y) > (1.1 * R) ** 2
    assert np.nanmax(np.abs(H[flat])) < 1e-12
    # the same cap turned outward is a bump: +1/R
    bump = n_true * np.array([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(mean_curvature(bump)[core], 1.0 / R, rtol=0.03)


def test_curvature_of_paraboloid_converges_with_resolution():
    # z = a (x^2 + y^2) / 2 has H = a (2 + a^2 r^2) / (2 (1 + a^2 r^2)^(3/2)) (upward normal)
    x, y = _grid(101)
    a = 0.02
    n = _normals_from_gradient(a * x, a * y)
    r2 = x * x + y * y
    expected = -a * (2 + a * a * r2) / (2 * (1 + a * a * r2) ** 1.5)
    H = mean_curvature(n)
    ok = np.isfinite(H)
    np.testing.assert_allclose(H[ok], expected[ok], rtol=2e-3)


def test_integrability_zero_for_a_surface_and_not_for_a_curl():
    R = 25.0
    n_true, _, x, y = _dimple(R, 61)
    curl = integrability(n_true)
    r = np.hypot(x, y)
    away = (r < 0.8 * R) | (r > 1.1 * R)  # the rim is a crease: no derivatives there
    assert np.nanmax(np.abs(curl[away])) < 1e-3
    assert np.nanmax(np.abs(curl)) > 0.1  # but the crease shows
    x2, y2 = _grid(31)
    gx, gy = 0.01 * x2 + 0.0 * y2, 0.01 * y2  # integrable: z = 0.005 r^2
    assert np.nanmax(np.abs(integrability(_normals_from_gradient(gx, gy)))) < 1e-12
    # p = -c y, q = c x: dp/dy - dq/dx = -2c everywhere
    c = 0.01
    rot = integrability(_normals_from_gradient(-c * y2, c * x2))
    np.testing.assert_allclose(rot[np.isfinite(rot)], -2 * c, rtol=1e-9)


@pytest.mark.parametrize("impl", ["numpy", "numba"])
def test_scaling_the_scans_keeps_the_normals_and_float32_stays_float32(impl):
    n_true, _, x, _ = _dimple(20.0, 41)
    scans = _render(n_true, np.full(x.shape, 0.6), ROT, alpha=45.0)
    lit = np.all(scans > 0, axis=0)
    a = flatbed_normals(scans, ROT, implementation=impl)
    b = flatbed_normals(3.0 * scans, ROT, implementation=impl)
    np.testing.assert_allclose(a.normals, b.normals, atol=1e-12)
    np.testing.assert_allclose(3.0 * a.albedo, b.albedo, rtol=1e-12)
    c = flatbed_normals(scans.astype(np.float32), ROT, implementation=impl)
    assert c.normals.dtype == np.float32
    assert _angle_deg(c.normals.astype(float), n_true)[lit].max() < 0.05


@pytest.mark.parametrize("impl", ["numpy", "numba"])
def test_residual_flags_a_misfit_and_nan_marks_missing_pixels(impl):
    x, _ = _grid(21)
    n_true = _normals_from_gradient(np.full(x.shape, 0.1), np.zeros(x.shape))
    scans = _render(n_true, np.full(x.shape, 0.5), ROT, alpha=45.0)
    scans[2, 5, 5] += 0.1  # a highlight in one scan
    scans[1, 7, 7] = np.nan  # not covered by scan 1
    mask = np.ones(x.shape, dtype=bool)
    mask[0, 0] = False
    fit = flatbed_normals(scans, ROT, mask=mask, implementation=impl)
    assert fit.residual[5, 5] > 0.01
    assert np.nanmedian(fit.residual) < 1e-9
    assert np.all(np.isnan(fit.normals[7, 7])) and np.isnan(fit.albedo[7, 7])
    assert np.all(np.isnan(fit.normals[0, 0]))


def test_wrong_inputs_are_refused():
    scans = np.ones((4, 8, 8))
    with pytest.raises(ValueError, match="scans must be a 3-D array"):
        flatbed_normals(np.ones((8, 8)), ROT)
    with pytest.raises(ValueError, match="one angle per scan"):
        flatbed_normals(scans, [0.0, 90.0, 180.0])
    with pytest.raises(ValueError, match="nearly coplanar"):
        flatbed_normals(scans, [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="alpha_deg must be in"):
        flatbed_normals(scans, ROT, alpha_deg=90.0)
    with pytest.raises(ValueError, match=r"mask must have shape \(8, 8\)"):
        flatbed_normals(scans, ROT, mask=np.ones((4, 4), bool))
    with pytest.raises(ValueError, match=r"normals must have shape \(H, W, 3\)"):
        mean_curvature(np.ones((8, 8, 2)))


@pytest.mark.parametrize("impl", ["numpy", "numba"])
def test_a_scan_in_attached_shadow_is_dropped(impl):
    x, _ = _grid(11)
    n_true = _normals_from_gradient(np.zeros(x.shape), np.full(x.shape, 1.5))  # steep, faces -y
    scans = _render(n_true, np.full(x.shape, 0.5), ROT, alpha=40.0)
    assert np.all(scans[0] == 0) and np.all(scans[1:] > 0)  # scan 0's lamp is behind
    fit = flatbed_normals(scans, ROT, alpha_deg=40.0, implementation=impl)
    assert _angle_deg(fit.normals, n_true).max() < 1e-4
    assert np.all(fit.dropped == 0)
    assert np.nanmax(fit.residual) < 1e-9
    plain = flatbed_normals(scans, ROT, alpha_deg=40.0, shadows="none", implementation=impl)
    assert _angle_deg(plain.normals, n_true).min() > 5.0  # least squares through the shadow
    assert np.all(plain.dropped == -1) and np.nanmin(plain.residual) > 0.01
    with pytest.raises(ValueError, match="shadows must be one of 'drop', 'none'"):
        flatbed_normals(scans, ROT, shadows="clip")


def test_numba_and_numpy_implementations_agree():
    n_true, _, x, _ = _dimple(20.0, 41)
    rng = np.random.default_rng(0)
    scans = _render(n_true, 0.5 + 0.1 * np.sin(x / 5.0), ROT, alpha=35.0)
    scans += rng.normal(0, 0.003, scans.shape)
    scans[1, 3, 4] = np.nan
    mask = np.ones(x.shape, bool)
    mask[:2] = False
    for shadows in ("drop", "none"):
        a = flatbed_normals(
            scans, ROT, alpha_deg=35.0, mask=mask, shadows=shadows, implementation="numpy"
        )
        b = flatbed_normals(
            scans, ROT, alpha_deg=35.0, mask=mask, shadows=shadows, implementation="numba"
        )
        for name in ("normals", "albedo", "residual", "slopes"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(a.dropped, b.dropped)
        assert (a.dropped >= 0).any() == (shadows == "drop")


def test_curvature_implementations_agree():
    n_true, _, x, y = _dimple(15.0, 41)
    n_true[3, 4] = np.nan
    mask = np.hypot(x, y) < 18
    for fn in (mean_curvature, integrability):
        a = fn(n_true, mask, implementation="numpy")
        b = fn(n_true, mask, implementation="numba")
        np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)


def test_light_azimuth_is_found_from_integrability_modulo_half_a_turn():
    from reconstruct import estimate_light_azimuth

    x, y = _grid(61)
    # an asymmetric relief: two bumps and a ridge
    z = 6 * np.exp(-((x - 8) ** 2 + (y - 5) ** 2) / 60.0) + 4 * np.exp(-((x + 10) ** 2) / 30.0)
    z -= 5 * np.exp(-((x + 3) ** 2 + (y + 12) ** 2) / 40.0)
    gy, gx = np.gradient(z)
    gy = -gy  # y = -row
    n_true = _normals_from_gradient(gx, gy)
    for azimuth in (70.0, 250.0, 115.0):
        scans = _render(n_true, np.full(x.shape, 0.6), ROT, alpha=40.0, azimuth=azimuth)
        est, curve = estimate_light_azimuth(scans, ROT, alpha_deg=40.0)
        assert abs((est - azimuth + 90.0) % 180.0 - 90.0) < 1.5
        assert curve.shape == (36, 2) and curve[:, 1].min() < 0.5 * curve[:, 1].max()
    with pytest.raises(ValueError, match="step_deg must be in"):
        estimate_light_azimuth(scans, ROT, step_deg=0.0)
