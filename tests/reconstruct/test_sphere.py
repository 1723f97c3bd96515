import numpy as np
import pytest

from reconstruct import find_sphere, sphere_normals, sphere_sample_mask
from tests.reconstruct._spheres import angles_deg, render_sphere


def test_find_sphere_subpixel_from_frames():
    frames, _, _ = render_sphere(size=200, radius=81.3, center=(97.4, 104.7))
    out = find_sphere(frames)
    assert abs(out.center[0] - 97.4) < 0.15
    assert abs(out.center[1] - 104.7) < 0.15
    assert abs(out.radius - 81.3) < 0.5
    assert out.rms < 0.5


def test_find_sphere_from_mask_and_partial_occlusion():
    frames, _, disc = render_sphere(size=200, radius=60.0, center=(90.2, 110.6))
    out = find_sphere(frames, mask=disc)
    assert abs(out.center[0] - 90.2) < 0.2 and abs(out.center[1] - 110.6) < 0.2
    assert abs(out.radius - 60.0) < 0.3
    # a dark wedge (e.g. a holder) leaves most of the outline: trimming keeps the fit
    frames[:, 150:, :] = 0
    out = find_sphere(frames)
    assert abs(out.center[0] - 90.2) < 0.3 and abs(out.radius - 60.0) < 0.8


def test_sphere_normals_axes_and_nan():
    n = sphere_normals((21, 21), (10, 10), 8)
    np.testing.assert_allclose(n[10, 10], [0, 0, 1])
    assert n[10, 17, 0] > 0.8  # right of the centre: x > 0
    assert n[3, 10, 1] > 0.8  # above the centre (smaller row): y > 0
    assert np.isnan(n[0, 0]).all()
    ok = np.all(np.isfinite(n), axis=2)
    np.testing.assert_allclose(np.linalg.norm(n[ok], axis=1), 1, atol=1e-12)


def test_perspective_normals_match_ray_sphere_geometry():
    # sphere of radius 0.06 m at 2 m on the axis, f = 2700 px
    f, d, r = 2700.0, 2.0, 0.06
    rho = f * r / np.sqrt(d**2 - r**2)
    n = sphere_normals((241, 241), (120, 120), rho, focal=f, principal_point=(120, 120))
    ortho = sphere_normals((241, 241), (120, 120), rho)
    # exact normal at a pixel: intersect the ray with the sphere
    row, col = 120, 120 + int(0.9 * rho)
    u = np.array([(col - 120) / f, -(row - 120) / f, -1.0])
    u /= np.linalg.norm(u)
    c = np.array([0, 0, -d])
    uc = u @ c
    t = uc - np.sqrt(uc**2 - d**2 + r**2)
    exact = (t * u - c) / r
    assert angles_deg(n[row, col], exact) < 0.05
    assert angles_deg(ortho[row, col], exact) > 0.5


def test_sample_mask_rim_saturation_dark():
    frames, _, disc = render_sphere()
    frames[0, 80, 80] = 5.0
    pixels, ok = sphere_sample_mask(frames, (79.7, 80.2), 72.0, rim=0.1, saturation=2.0)
    rows, cols = np.mgrid[0:160, 0:160]
    rr = np.hypot(cols - 79.7, rows - 80.2) / 72.0
    assert not pixels[rr > 0.9].any()
    assert pixels[(rr < 0.85) & (frames.max(axis=0) > 0.05)].all()
    assert pixels[80, 80] and not ok[0, 80, 80] and ok[1, 80, 80]
    with pytest.raises(ValueError, match="rim must be in"):
        sphere_sample_mask(frames, (80, 80), 72.0, rim=1.5)


def test_find_sphere_rejects_flat_image():
    with pytest.raises(ValueError, match="no bright sphere"):
        find_sphere(np.zeros((3, 20, 20)))
