import warnings

import numpy as np
import pytest

from reconstruct import (
    Calibration,
    calibrate_sphere,
    ebps_normals,
    photoface_normals,
    render_virtual_sphere,
    sphere_normals,
    woodham_normals,
)
from reconstruct._ebps import default_dark_threshold
from tests.reconstruct._spheres import LIGHTS, angles_deg, render_sphere


@pytest.fixture(scope="module")
def spheres():
    out = {}
    for name, gloss in (("lambert", 0.0), ("glossy", 0.35)):
        frames, _, _ = render_sphere(size=170, radius=78.0, gloss=gloss)
        cal = calibrate_sphere(frames, degree=6, table_size=10000, rig="test-rig")
        test = render_sphere(size=130, radius=58.0, center=(63.1, 66.4), gloss=gloss, albedo=0.6)
        out[name] = (cal, test)
    return out


def _errors(normals, truth, region):
    return angles_deg(normals[region], truth[region])


@pytest.mark.parametrize("name", ["lambert", "glossy"])
def test_sphere_render_is_recovered(spheres, name):
    cal, (frames, truth, disc) = spheres[name]
    res = ebps_normals(frames, cal)
    region = res.valid & disc & (truth[..., 2] > 0.3)
    err = _errors(res.normals, truth, region)
    assert np.median(err) < 0.5
    assert err.mean() < (0.8 if name == "lambert" else 1.2)
    np.testing.assert_allclose(np.median(res.albedo[region]), 0.6, rtol=0.01)
    assert res.normals.dtype == np.float64 and res.implementation == "numba"


def test_glossy_ebps_beats_lambertian_baselines(spheres):
    cal, (frames, truth, disc) = spheres["glossy"]
    res = ebps_normals(frames, cal)
    region = res.valid & disc & (truth[..., 2] > 0.3)
    wn, _ = woodham_normals(frames, LIGHTS)
    pn, _, _ = photoface_normals(frames, LIGHTS)
    e = _errors(res.normals, truth, region).mean()
    assert e < 0.5 * np.nanmean(_errors(wn, truth, region))
    assert e < 0.5 * np.nanmean(_errors(pn, truth, region))


def test_normals_invariant_to_global_intensity_scale(spheres):
    cal, (frames, _, _) = spheres["glossy"]
    a = ebps_normals(frames.astype(np.float32), cal)
    b = ebps_normals(frames.astype(np.float32) * 37.5, cal)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert np.nanmax(angles_deg(a.normals[a.valid], b.normals[b.valid])) < 1e-3
    np.testing.assert_allclose(b.albedo[b.valid], 37.5 * a.albedo[a.valid], rtol=1e-4)
    assert a.normals.dtype == np.float32


def test_dark_and_under_lit_pixels_get_nan_and_are_marked(spheres):
    cal, (frames, _, disc) = spheres["lambert"]
    frames = frames.copy()
    frames[:, 60:64, 60:64] = 0.0  # dark in all frames
    frames[:2, 70:72, 70:72] = 0.0  # only two lit frames
    res = ebps_normals(frames, cal)
    for sl in (np.s_[60:64, 60:64], np.s_[70:72, 70:72]):
        assert np.isnan(res.normals[sl]).all() and np.isnan(res.albedo[sl]).all()
        assert res.marked[sl].all() and not res.valid[sl].any()
    assert res.marked[~disc].all()  # the background is dark too
    inside = disc & ~res.marked
    assert np.isfinite(res.normals[inside]).all()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_lit_frames_are_those_above_the_dark_threshold_exactly(spheres, dtype):
    # float32 frames are compared in float32 with the threshold rounded down: values at
    # the float32 neighbours of a threshold that float32 cannot hold fall on the right side
    cal, (frames, _, disc) = spheres["lambert"]
    dark = 0.1 + 1e-9  # between two float32 values
    below = np.float32(dark)  # compared in float64 (numpy would compare in float32)
    below = below if float(below) < dark else np.nextafter(below, np.float32(0))
    above = np.nextafter(below, np.float32(1))
    f = frames.astype(dtype)
    f[0, 60:62, 60:64] = below
    f[1, 60:62, 60:64] = above
    expected = (f.astype(np.float64) > dark).sum(axis=0)
    for kwargs in ({}, {"method": "brute", "implementation": "numpy"}):
        res = ebps_normals(f, cal, dark_threshold=dark, **kwargs)
        np.testing.assert_array_equal(res.n_lit, expected)
        assert (res.n_lit[60:62, 60:64] == 3).all()  # 'above' lit, 'below' not


def test_brute_force_and_gauss_newton_agree_with_fast_path(spheres):
    cal, (frames, truth, disc) = spheres["glossy"]
    fast = ebps_normals(frames, cal)
    ref = ebps_normals(frames, cal, method="brute", refine="gauss-newton", implementation="numpy")
    both = fast.valid & ref.valid & (truth[..., 2] > 0.3)
    assert np.mean(angles_deg(fast.normals[both], ref.normals[both])) < 0.1
    assert ref.implementation == "numpy"


def test_virtual_reference_matches_real_frames(spheres):
    cal, _ = spheres["lambert"]
    frames, _, _ = render_sphere(size=170, radius=78.0)
    n = sphere_normals((170, 170), cal.sphere["center"], cal.sphere["radius"])
    virtual = render_virtual_sphere(cal.coefficients, cal.degree, n)
    inner = np.all(np.isfinite(n), axis=2) & (n[..., 2] > 0.4)
    assert np.abs(virtual[:, inner] - frames[:, inner]).mean() < 0.01
    assert cal.residuals.shape == (4,) and cal.residuals.max() < 0.02


def test_mismatched_calibration_is_refused(spheres):
    cal, (frames, _, _) = spheres["lambert"]
    with pytest.raises(ValueError, match="frames have 3 lights but the calibration was made for 4"):
        ebps_normals(frames[:3], cal)
    with pytest.raises(ValueError, match="frames come from rig 'other' but the calibration"):
        ebps_normals(frames, cal, rig="other")
    with pytest.raises(ValueError, match="calibration must be a Calibration"):
        ebps_normals(frames, {"rig": "x"})
    with pytest.raises(ValueError, match="min_lit must be an integer >= 3"):
        ebps_normals(frames, cal, min_lit=2)


def test_calibration_validates_itself(spheres):
    cal, _ = spheres["lambert"]
    kw = dict(
        rig="r",
        degree=6,
        coefficients=cal.coefficients,
        table_normals=cal.table_normals,
        table_signatures=cal.table_signatures,
        residuals=cal.residuals,
        created="2026-01-01T00:00:00+00:00",
    )
    Calibration(**kw)
    with pytest.raises(ValueError, match=r"coefficients must have shape \(n_lights, 36\)"):
        Calibration(**{**kw, "degree": 5})
    with pytest.raises(ValueError, match="table_signatures must have"):
        Calibration(**{**kw, "table_signatures": cal.table_signatures[:10]})
    with pytest.raises(ValueError, match="light_ids must name 4 lights"):
        Calibration(**{**kw, "light_ids": ("a", "b")})


def test_a_mask_changes_no_value_inside_it(spheres):
    # full runs of valid pixels take the kernel's branch-free path, masked ones its
    # per-pixel path: the same numbers
    cal, (frames, _, _) = spheres["glossy"]
    inner = frames[:, 40:90, 40:90].copy()  # inside the disc: every pixel lit
    inner[1, 5, 5] = np.nan
    inner[2, 7, 9] = np.inf
    full = ebps_normals(inner, cal)
    assert full.valid.sum() == inner[0].size - 2
    for sl in (np.s_[5, 5], np.s_[7, 9]):
        assert not full.valid[sl] and full.marked[sl] and np.isnan(full.normals[sl]).all()
    mask = np.random.default_rng(6).random(inner.shape[1:]) < 0.5
    part = ebps_normals(inner, cal, mask=mask)
    assert part.dark_threshold == full.dark_threshold
    np.testing.assert_array_equal(part.valid, full.valid & mask)
    np.testing.assert_array_equal(part.n_lit, full.n_lit)
    for name in ("normals", "albedo", "residual"):
        a, b = getattr(part, name), getattr(full, name)
        np.testing.assert_array_equal(a[part.valid], b[part.valid])
        assert np.isnan(a[~part.valid]).all()


def _dark_threshold_reference(frames, fraction=0.01):
    """The definition in numpy: the percentile of the finite per-pixel maxima."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels
        peak = np.nanmax(np.asarray(frames), axis=0)
    finite = peak[np.isfinite(peak)]
    return 0.0 if finite.size == 0 else float(fraction * np.percentile(finite, 99.9))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dark_threshold_is_the_numpy_percentile(dtype):
    rng = np.random.default_rng(5)
    holes = rng.random((4, 120, 160))
    gappy = rng.random((4, 120, 160))
    gappy[holes < 0.1] = np.nan
    gappy[holes > 0.98] = np.inf
    gappy[(holes > 0.5) & (holes < 0.52)] = -np.inf
    cases = [
        rng.random((4, 120, 160)),
        rng.exponential(size=(3, 50, 70)) ** 4,  # a long bright tail
        np.round(rng.random((4, 40, 40)) * 5),  # ties everywhere
        np.sort(rng.random((4, 200 * 150)), axis=1).reshape(4, 200, 150),  # ascending
        rng.random((4, 1, 1)),
        rng.random((3, 7)),  # not 3-D
        gappy,
    ]
    for frames in cases:
        frames = frames.astype(dtype)
        got = default_dark_threshold(frames)
        want = _dark_threshold_reference(frames)
        # the same order statistics; numpy interpolates float32 data in float32
        np.testing.assert_allclose(got, want, rtol=1e-12 if dtype == np.float64 else 1e-6)
        np.testing.assert_allclose(default_dark_threshold(frames * 37.5), 37.5 * got, rtol=1e-6)
    assert default_dark_threshold(np.full((3, 4, 4), np.nan, dtype=dtype)) == 0.0
    ints = np.arange(12, dtype=np.uint16).reshape(3, 4)
    assert default_dark_threshold(ints) == _dark_threshold_reference(ints)
