import numpy as np
import pytest

from capture import load_diligent
from tests.conftest import require_dataset


@pytest.fixture(scope="module")
def ball(datasets):
    return load_diligent(require_dataset(datasets, "diligent_ball") / "ballPNG")


def test_shapes_and_units(ball):
    n = ball.frames.shape[0]
    assert ball.frames.shape == (96, 176, 176) and ball.frames.dtype == np.float32
    assert ball.light_directions.shape == (n, 3) and ball.light_intensities.shape == (n,)
    np.testing.assert_allclose(np.linalg.norm(ball.light_directions, axis=1), 1, atol=1e-9)
    assert ball.mask.dtype == bool and 15000 < ball.mask.sum() < 16500
    inside = np.all(np.isfinite(ball.normals), axis=2)
    assert (inside <= ball.mask).all() and inside.sum() > 0.95 * ball.mask.sum()
    np.testing.assert_allclose(np.linalg.norm(ball.normals[inside], axis=1), 1, atol=1e-9)


def test_sign_conventions_against_the_images(ball):
    """x right, y up (= -row), z toward the camera, for normals and lights alike."""
    n = ball.normals
    rows, cols = np.nonzero(ball.mask)
    r0, c0 = rows.mean(), cols.mean()
    right = (cols > c0 + 30) & (np.abs(rows - r0) < 5)
    top = (rows < r0 - 30) & (np.abs(cols - c0) < 5)
    assert (n[rows[right], cols[right], 0] > 0.3).all()
    assert (n[rows[top], cols[top], 1] > 0.3).all()
    assert (n[ball.mask & np.all(np.isfinite(n), axis=2), 2] >= 0).all()
    # the glossy ball's highlight sits at the half vector of light and view
    view = np.array([0.0, 0.0, 1.0])
    errs = []
    for i in range(0, 96, 7):
        img = np.where(ball.mask, ball.frames[i], -1)
        r, c = np.unravel_index(np.argmax(img), img.shape)
        half = ball.light_directions[i] + view
        half /= np.linalg.norm(half)
        errs.append(np.degrees(np.arccos(np.clip(n[r, c] @ half, -1, 1))))
    assert np.median(errs) < 5


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no DiLiGenT folder"):
        load_diligent(tmp_path / "nothing")


def test_ebps_half_sphere_error_below_bound(ball):
    """Calibrate on one colour of an 8x8 checkerboard of the ball, measure on the other."""
    from facebooth.evaluate._normals import angles_deg, half_sphere_test
    from reconstruct import woodham_normals

    err, ok, _ = half_sphere_test(ball.frames, ball.mask, ball.normals, block=8)
    assert ok.sum() > 6000
    wn, _ = woodham_normals(ball.frames, ball.light_directions)
    woodham = np.nanmean(angles_deg(wn[ok], ball.normals[ok]))
    assert err.mean() < 2.0  # the target (measured: about 1.5)
    assert err.mean() < 0.6 * woodham
