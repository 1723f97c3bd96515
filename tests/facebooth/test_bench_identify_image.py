"""``facebooth bench identify-image``'s known/unknown equal error rate and its threshold."""

import numpy as np
import pytest

from facebooth.bench._identify_image import _eer


def test_separated_distances_give_no_error_at_the_largest_known_distance():
    known = np.array([0.02, 0.05, 0.07])
    unknown = np.array([0.09, 0.12, 0.2, 0.3])
    rate, threshold = _eer(known, unknown)
    assert rate == 0.0
    assert threshold == 0.07  # every known accepted, every unknown refused


def test_overlapping_distances_balance_the_two_errors_at_the_threshold():
    rng = np.random.default_rng(5)
    known = rng.normal(0.08, 0.02, 200)
    unknown = rng.normal(0.12, 0.02, 300)
    rate, threshold = _eer(known, unknown)
    false_reject = np.mean(known > threshold)
    false_accept = np.mean(unknown <= threshold)
    assert abs(false_reject - false_accept) < 0.02
    assert rate == pytest.approx((false_reject + false_accept) / 2, abs=0.01)
    assert 0.08 < threshold < 0.12


def test_no_decision_without_both_kinds():
    assert np.isnan(_eer(np.array([]), np.array([0.1]))).all()
