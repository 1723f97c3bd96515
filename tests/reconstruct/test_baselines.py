import numpy as np
import pytest

from reconstruct import photoface_normals, sphere_light_directions, woodham_normals
from tests.reconstruct._spheres import LIGHTS, angles_deg, render_sphere


def test_woodham_exact_on_fully_lit_lambertian_sphere():
    frames, truth, disc = render_sphere(albedo=0.7)
    n, rho = woodham_normals(frames, LIGHTS)
    lit = disc & (np.einsum("hwk,mk->mhw", np.nan_to_num(truth), LIGHTS) > 0).all(axis=0)
    assert angles_deg(n[lit], truth[lit]).max() < 1e-4
    np.testing.assert_allclose(rho[lit], 0.7)
    assert np.isnan(n[~disc]).all()


def test_woodham_light_intensities_and_dtype():
    frames, truth, disc = render_sphere()
    inten = np.array([1.0, 2.0, 0.5, 1.5])
    scaled = (frames * inten[:, None, None]).astype(np.float32)
    n, rho = woodham_normals(scaled, LIGHTS, inten)
    lit = disc & (truth[..., 2] > 0.9)
    assert angles_deg(n[lit], truth[lit]).max() < 1e-3
    assert n.dtype == np.float32


def test_photoface_shadow_check_recovers_attached_shadows():
    frames, truth, disc = render_sphere()
    shade = np.einsum("hwk,mk->mhw", np.nan_to_num(truth), LIGHTS)
    one_shadow = disc & ((shade <= 0).sum(axis=0) == 1)
    assert one_shadow.sum() > 100
    n4, _ = woodham_normals(frames, LIGHTS)
    n, _, used3 = photoface_normals(frames, LIGHTS)
    assert angles_deg(n[one_shadow], truth[one_shadow]).max() < 1e-4
    assert angles_deg(n4[one_shadow], truth[one_shadow]).mean() > 1.0
    assert used3[one_shadow].all()
    full = disc & (shade > 0.05).all(axis=0)
    assert not used3[full].any()


def test_sphere_light_directions_recover_lights():
    frames, truth, disc = render_sphere()
    dirs, inten = sphere_light_directions(frames, truth)
    assert angles_deg(dirs, LIGHTS).max() < 0.5
    np.testing.assert_allclose(inten, 1.0, rtol=0.02)


def test_baseline_input_errors():
    frames, _, _ = render_sphere(size=20, radius=8)
    with pytest.raises(ValueError, match=r"light_directions must have shape \(4, 3\)"):
        woodham_normals(frames, LIGHTS[:3])
    with pytest.raises(ValueError, match="at least 4 lights for PHOTOFACE"):
        photoface_normals(frames[:3], LIGHTS[:3])
    with pytest.raises(ValueError, match="light_intensities must be positive"):
        woodham_normals(frames, LIGHTS, np.zeros(4))
