"""Shot-noise weighted robust cone distance with saturated pixels left out."""

import numpy as np
import pytest
from scipy.optimize import nnls

from recognition import (
    ConeMatcher,
    cone_projection,
    cone_template,
    extreme_rays,
    robust_cone_distance,
)
from tests.recognition.test_cones import _ellipsoid


@pytest.fixture(scope="module")
def cone():
    alb, n, h, m = _ellipsoid(tex=0.3)
    t = cone_template(alb, n, h, m, n_rays=120, dims=None, shadows="attached")
    rays, _ = extreme_rays(alb, n, mask=m, n_rays=120, shadows="attached")
    return t, np.nan_to_num(rays) * 200.0, m  # rays in grey levels


def test_images_in_the_cone_stay_at_distance_zero(cone):
    t, rays, m = cone
    exact = 0.7 * rays[3] + 0.2 * rays[40] + 0.05 * rays[99]
    d = robust_cone_distance(t, exact, noise_floor=5.0, saturation=250.0)
    assert d[0] < 1e-5
    fit, coef, dist = cone_projection(
        t, exact, loss="huber", noise_floor=5.0, saturation=250.0, threshold=0.5
    )
    np.testing.assert_allclose(dist, d[0], atol=1e-12)
    # the coefficients are back in the probe's grey levels
    np.testing.assert_allclose(fit[m], exact[m], atol=1e-3 * exact.max())
    assert robust_cone_distance(t, np.zeros(m.shape), noise_floor=5.0)[0] == 0.0


def test_saturated_pixels_are_left_out(cone):
    t, rays, m = cone
    bright = 3.0 * (rays[3] + 0.3 * rays[60])
    clipped = np.minimum(bright, 255.0)
    assert np.mean(clipped[m] >= 255) > 0.05  # a real share of the face is saturated
    d_kept = robust_cone_distance(t, clipped)[0]
    d_left_out = robust_cone_distance(t, clipped, saturation=255.0)[0]
    assert d_kept > 0.02 and d_left_out < 1e-5


def test_weights_match_a_reference_weighted_nnls(cone):
    t, rays, m = cone
    rng = np.random.default_rng(4)
    probe = (0.5 * rays[10] + 0.3 * rays[77]) + rng.uniform(0, 20, size=m.shape)
    x = probe[m].astype(float)
    r = t.rays.astype(float)
    floor = 5.0
    # least-squares cone fit of the unit probe, weights from it, weighted NNLS
    s = np.linalg.norm(x)
    a, _ = nnls(r.T, x / s)
    w = 1.0 / (floor / s + 0.5 * (x / s + a @ r))
    sw = np.sqrt(w / w.mean())
    _, rnorm = nnls((r * sw).T, x / s * sw)
    want = rnorm / np.linalg.norm(x / s * sw)
    # a huge Huber threshold without reweighting is the weighted least-squares fit
    got = robust_cone_distance(t, probe, noise_floor=floor, threshold=1e9, n_iter=0)[0]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # the weights matter: the unweighted distance differs
    plain = robust_cone_distance(t, probe, threshold=1e9, n_iter=0)[0]
    assert abs(plain - want) > 0.05 * want


def test_noise_options_are_checked(cone):
    t, _, m = cone
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="noise_floor must be a positive number"):
            robust_cone_distance(t, np.zeros(m.shape), noise_floor=bad)
        with pytest.raises(ValueError, match="saturation must be a positive number"):
            robust_cone_distance(t, np.zeros(m.shape), saturation=bad)
    with pytest.raises(ValueError, match='need loss="huber"'):
        ConeMatcher("cone", noise_floor=5.0).fit([t])
    m_ok = ConeMatcher("cone", loss="huber", noise_floor=5.0, saturation=250.0).fit([t, t])
    assert m_ok.distances(np.ones(m.shape)).shape == (1, 2)
