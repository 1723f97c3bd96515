import io

import numpy as np
import pytest

from reconstruct import (
    SignatureTable,
    calibrate_sphere,
    evaluate_shading,
    fibonacci_hemisphere,
    fit_shading,
    monomial_basis,
    monomial_exponents,
)
from tests.reconstruct._spheres import angles_deg, render_sphere


@pytest.fixture(scope="module")
def glossy_calibration():
    frames, _, _ = render_sphere(size=180, radius=82.0, gloss=0.3)
    return calibrate_sphere(frames, degree=6, table_size=10000)


def _test_normals(rng, n, zmin):
    v = rng.normal(size=(4 * n, 3))
    v[:, 2] = np.abs(v[:, 2])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v[v[:, 2] > zmin][:n]


def test_fibonacci_hemisphere_is_uniform():
    n = fibonacci_hemisphere(2000)
    assert n.shape == (2000, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1)
    assert n[:, 2].min() > 0
    d = np.sort(np.arccos(np.clip(n @ n.T, -1, 1)), axis=1)[:, 1]
    assert d.max() / d.min() < 3  # no clusters, no holes
    with pytest.raises(ValueError, match="table_size must be an integer"):
        fibonacci_hemisphere(3)


def test_monomial_basis_count_and_gradient():
    for d in (1, 3, 6):
        assert monomial_exponents(d).shape == ((d + 1) ** 2, 3)
        assert set(monomial_exponents(d).sum(axis=1)) == {d, d - 1}
    rng = np.random.default_rng(0)
    n = rng.normal(size=(5, 3))
    b, g = monomial_basis(n, 4, derivatives=True)
    eps = 1e-6
    for k in range(3):
        dn = np.zeros(3)
        dn[k] = eps
        fd = (monomial_basis(n + dn, 4) - monomial_basis(n - dn, 4)) / (2 * eps)
        np.testing.assert_allclose(g[:, :, k], fd, rtol=1e-6, atol=1e-8)
    with pytest.raises(ValueError, match="degree must be an integer"):
        monomial_exponents(0)


def test_fit_recovers_a_polynomial_shading_exactly():
    rng = np.random.default_rng(1)
    normals = _test_normals(rng, 3000, 0.05)
    true = rng.normal(size=(3, 25))
    obs = (monomial_basis(normals, 4) @ true.T).T
    coefs, resid = fit_shading(normals, obs, degree=4, robust=False, ridge=0)
    np.testing.assert_allclose(evaluate_shading(coefs, normals, 4, clip=False).T, obs, atol=1e-8)
    assert resid.max() < 1e-8


def test_robust_fit_ignores_outliers():
    rng = np.random.default_rng(2)
    normals = _test_normals(rng, 3000, 0.05)
    light = np.array([0.3, 0.2, 0.93])
    obs = np.clip(normals @ light, 0, None)[None, :] + 0.5
    bad = rng.choice(3000, 150, replace=False)
    dirty = obs.copy()
    dirty[0, bad] += 3.0
    plain, _ = fit_shading(normals, dirty, degree=3, robust=False)
    robust, _ = fit_shading(normals, dirty, degree=3, robust=True)
    good = np.setdiff1d(np.arange(3000), bad)
    err_plain = np.abs(evaluate_shading(plain, normals, 3)[good, 0] - obs[0, good]).mean()
    err_robust = np.abs(evaluate_shading(robust, normals, 3)[good, 0] - obs[0, good]).mean()
    assert err_robust < 0.2 * err_plain


def test_grid_search_is_exact_nearest_even_near_horizon(glossy_calibration):
    table = glossy_calibration.table
    rng = np.random.default_rng(3)
    for zmin, zmax in ((0.0, 0.2), (0.2, 1.0)):
        v = _test_normals(rng, 20000, zmin)
        v = v[v[:, 2] < zmax][:3000]
        s = evaluate_shading(glossy_calibration.coefficients, v, 6)
        s = s[(s > 1e-3).sum(axis=1) >= 1]
        s = s * (1 + 0.05 * rng.normal(size=s.shape))  # off the signature surface
        s = np.abs(s)
        _, _, _, idx_grid = table.lookup(s, method="grid-exact", refine="none")
        _, _, _, idx_brute = table.lookup(s, method="brute", refine="none")
        # ties aside, the same entry: compare signature distances
        sn = s / np.linalg.norm(s, axis=1, keepdims=True)
        d_grid = np.linalg.norm(sn - table.signatures[idx_grid], axis=1)
        d_brute = np.linalg.norm(sn - table.signatures[idx_brute], axis=1)
        np.testing.assert_allclose(d_grid, d_brute, atol=1e-12)


def test_refined_lookup_beats_quantization_and_agrees_with_brute_force(glossy_calibration):
    cal = glossy_calibration
    table = cal.table
    rng = np.random.default_rng(4)
    v = _test_normals(rng, 5000, 0.45)  # where all four lights see the point
    s = evaluate_shading(cal.coefficients, v, 6)
    keep = (s > 1e-3 * s.max()).all(axis=1)
    v, s = v[keep], s[keep] * rng.uniform(0.2, 1.0, size=(keep.sum(), 1))
    plain, _, _, _ = table.lookup(s, method="brute", refine="none", implementation="numpy")
    fast, alb, res, _ = table.lookup(s, method="grid", refine="affine", implementation="numba")
    certified, c_alb, c_res, _ = table.lookup(s, method="grid-exact", refine="affine")
    ref, r_alb, r_res, _ = table.lookup(s, method="brute", refine="affine", implementation="numpy")
    exact, _, _, _ = table.lookup(s, method="brute", refine="gauss-newton")
    e_plain = angles_deg(plain, v).mean()
    e_fast = angles_deg(fast, v).mean()
    assert 0.3 < e_plain < 1.0  # the table's own quantization
    assert e_fast <= 0.3 and e_fast < 0.5 * e_plain
    # the certified search + affine step of the kernel = the numpy reference (float64
    # records: to rounding); the seeded search may start one entry away, its step lands
    # as close
    assert angles_deg(certified, ref).max() < 1e-9
    np.testing.assert_allclose(c_alb, r_alb, rtol=1e-12)
    np.testing.assert_allclose(c_res, r_res, rtol=0, atol=1e-12)
    assert np.percentile(angles_deg(fast, ref), 99) < 0.1 and angles_deg(fast, ref).max() < 0.3
    e_exact = angles_deg(exact, v)
    assert np.median(e_exact) < 1e-6 and e_exact.mean() < 0.1  # Gauss-Newton: exact inverse
    assert res.mean() < 1e-2


def test_lookup_refuses_wrong_light_count_and_options(glossy_calibration):
    table = glossy_calibration.table
    with pytest.raises(ValueError, match=r"intensities must have shape \(P, 4\)"):
        table.lookup(np.ones((5, 3)))
    with pytest.raises(ValueError, match="method must be one of"):
        table.lookup(np.ones((5, 4)), method="kdtree")
    with pytest.raises(ValueError, match="refine must be one of"):
        table.lookup(np.ones((5, 4)), refine="newton")
    with pytest.raises(ValueError, match="implementation='numpy' runs method='brute'"):
        table.lookup(np.ones((5, 4)), implementation="numpy")


def test_table_from_model_is_deterministic(glossy_calibration):
    cal = glossy_calibration
    t = SignatureTable.from_model(cal.coefficients, cal.degree, 500)
    np.testing.assert_allclose(np.linalg.norm(t.signatures, axis=1), 1)
    assert (t.signatures >= 0).all()
    t2 = SignatureTable.from_model(cal.coefficients, cal.degree, 500)
    np.testing.assert_array_equal(t.signatures, t2.signatures)


def _round_trip(state: dict) -> dict:
    """``state`` through an npz file in memory, as a cache on disk keeps it."""
    buf = io.BytesIO()
    np.savez(buf, **state)
    buf.seek(0)
    with np.load(buf, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def test_a_table_restored_from_its_lookup_state_looks_up_bit_for_bit(
    glossy_calibration, monkeypatch
):
    cal = glossy_calibration
    built = SignatureTable.from_model(cal.coefficients, cal.degree, 3000)
    state = _round_trip(built.lookup_state())

    def no_build(*args, **kwargs):
        raise AssertionError("a restored table must not rebuild its grid")

    monkeypatch.setattr("reconstruct._signature.cKDTree", no_build)
    restored = SignatureTable.from_lookup_state(state)
    rng = np.random.default_rng(5)
    normals = _test_normals(rng, 400, 0.05)
    intensities = 0.6 * evaluate_shading(cal.coefficients, normals, cal.degree)
    lit = np.linalg.norm(intensities, axis=1) > 0
    got = restored.lookup(intensities[lit])
    want = built.lookup(intensities[lit])
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    # and it is a real look-up: the refinement leaves a small part of the table's spacing
    spacing_deg = np.degrees(np.sqrt(2 * np.pi / 3000))
    assert np.median(angles_deg(got[0], normals[lit])) < 0.1 * spacing_deg


def test_a_lookup_state_without_its_structures_is_refused(glossy_calibration):
    cal = glossy_calibration
    state = SignatureTable.from_model(cal.coefficients, cal.degree, 500).lookup_state()
    del state["aux.pinv"]
    with pytest.raises(ValueError, match="without 'aux.pinv'"):
        SignatureTable.from_lookup_state(state)
    grid_free = {k: v for k, v in state.items() if not k.startswith("grid.")}
    with pytest.raises(ValueError, match="lookup_state"):
        SignatureTable.from_lookup_state(grid_free)


def test_a_calibration_uses_a_table_of_its_own_model_only(glossy_calibration):
    cal = glossy_calibration
    own = SignatureTable.from_model(cal.coefficients, cal.degree, 500)
    other = SignatureTable.from_model(cal.coefficients * 1.5, cal.degree, 500)
    with pytest.raises(ValueError, match="table must tabulate this calibration's shading model"):
        cal.use_table(other)
    cal.use_table(own)
    assert cal.table is own
