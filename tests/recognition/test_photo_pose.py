"""The pose of a photo fitted to a surface and its cone: projection conventions and a pose
recovered from a photo rendered with a known pose."""

from types import SimpleNamespace

import numpy as np
import pytest

from recognition import PhotoFit, initial_pose, photo_to_grid, project_points


def _axis(*, yaw=0.0, pitch=0.0, roll=0.0, k=2.0):
    return np.array([100.0, 80.0, np.log(k), yaw, pitch, roll])


def test_each_angle_turns_the_axes_as_documented():
    nose = np.array([[0.0, 0.0, 10.0]])  # 10 mm out of the face, toward the camera
    right = np.array([[10.0, 0.0, 0.0]])
    a = 0.3
    # yaw turns the nose to the image's right, pitch down (rows grow downward)
    c, r = project_points(nose, _axis(yaw=a))
    assert c[0] == pytest.approx(100 + 20 * np.sin(a)) and r[0] == pytest.approx(80)
    c, r = project_points(nose, _axis(pitch=a))
    assert c[0] == pytest.approx(100) and r[0] == pytest.approx(80 + 20 * np.sin(a))
    # roll turns x toward y (up: the row decreases)
    c, r = project_points(right, _axis(roll=a))
    assert c[0] == pytest.approx(100 + 20 * np.cos(a)) and r[0] == pytest.approx(
        80 - 20 * np.sin(a)
    )


def test_rotation_is_roll_after_yaw_after_pitch():
    pts = np.random.default_rng(0).normal(size=(20, 3)) * 30
    yaw, pitch, roll = 0.2, -0.15, 0.1
    cy, sy, cp, sp, cr, sr = (f(t) for t in (yaw, pitch, roll) for f in (np.cos, np.sin))
    rz = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    cam = pts @ (rz @ ry @ rx).T
    c, r = project_points(pts, _axis(yaw=yaw, pitch=pitch, roll=roll, k=1.5))
    np.testing.assert_allclose(c, 100 + 1.5 * cam[:, 0], atol=1e-9)
    np.testing.assert_allclose(r, 80 - 1.5 * cam[:, 1], atol=1e-9)


def test_initial_pose_from_a_face_box():
    crop = SimpleNamespace(raw_box=(40, 30, 144, 160))
    pose = initial_pose(crop)
    assert pose[0] == 40 + 72 and pose[1] > 30 + 80  # the nose tip below the box centre
    assert np.exp(pose[2]) == pytest.approx(1.0)  # 144 px for a 144 mm box
    assert np.exp(initial_pose(crop, px_per_mm=2.5)[2]) == pytest.approx(2.5)
    with pytest.raises(ValueError, match="px_per_mm must be a positive number"):
        initial_pose(crop, px_per_mm=0.0)


@pytest.fixture(scope="module")
def textured_scene():
    """A dome of points, a smooth random texture, and the pose the 'cone' was made at."""
    rng = np.random.default_rng(1)
    rows, cols = np.mgrid[0:240, 0:320].astype(np.float64)
    image = np.zeros((240, 320))
    for cx, cy, s, a in zip(
        rng.uniform(0, 320, 120), rng.uniform(0, 240, 120), rng.uniform(4, 10, 120),
        rng.uniform(0.2, 1.0, 120), strict=True,
    ):  # fmt: skip
        image += a * np.exp(-((cols - cx) ** 2 + (rows - cy) ** 2) / (2 * s * s))
    image = image.astype(np.float32)
    G = 33
    v, u = np.mgrid[0:G, 0:G]
    u = (u - 16) * 2.5
    v = (16 - v) * 2.5
    mask = u**2 + v**2 <= 40.0**2
    points = np.stack([u[mask], v[mask], 30.0 - (u[mask] ** 2 + v[mask] ** 2) / 80.0], axis=1)
    truth = np.array(
        [160.0, 120.0, np.log(1.6), np.deg2rad(6.0), np.deg2rad(-4.0), np.deg2rad(5.0)]
    )
    # the photo's values at the true pose span the one-dimensional "cone"
    from recognition._photo_pose import _sample

    x = _sample(image, *project_points(points, truth))
    cone = SimpleNamespace(basis=(x / np.linalg.norm(x))[:, None], mask=mask)
    return image, cone, points, truth


def test_pose_is_recovered_from_a_photo_rendered_with_it(textured_scene):
    image, cone, points, truth = textured_scene
    start = truth + np.array([7.0, -6.0, 0.06, 0.0, 0.0, 0.0])
    fit = photo_to_grid(image, cone, points, start)
    assert isinstance(fit, PhotoFit)
    np.testing.assert_allclose(fit.pose[:2], truth[:2], atol=0.3)
    assert abs(np.exp(fit.pose[2] - truth[2]) - 1) < 0.01
    np.testing.assert_allclose(np.rad2deg(fit.pose[3:]), np.rad2deg(truth[3:]), atol=1.0)
    assert fit.subspace_distance < 0.02
    assert fit.grid_image.shape == cone.mask.shape
    assert np.isnan(fit.grid_image[~cone.mask]).all()


def test_pose_stays_within_its_bounds(textured_scene):
    image, cone, points, truth = textured_scene
    # the truth lies 20 px away; the nose tip may move 8 px and the angles 2 degrees
    start = truth + np.array([20.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    fit = photo_to_grid(image, cone, points, start, search_px=8.0, max_angle_deg=2.0)
    assert abs(fit.pose[0] - start[0]) <= 8.0 + 1e-9 and abs(fit.pose[1] - start[1]) <= 8.0 + 1e-9
    assert np.all(np.abs(fit.pose[3:]) <= np.deg2rad(2.0) + 1e-12)
