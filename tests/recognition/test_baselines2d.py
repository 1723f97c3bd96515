"""The 2-D recognisers on images of known structure."""

import numpy as np
import pytest

from recognition import CorrelationClassifier, EigenfacesClassifier, LinearSubspaceClassifier


def _classes(n_classes=4, p=200, seed=0):
    """Each class: images in a random 3-D non-negative subspace (Lambertian-like)."""
    rng = np.random.default_rng(seed)
    bases = rng.uniform(0, 1, size=(n_classes, 3, p))
    train, ytr, test, yte = [], [], [], []
    for k, b in enumerate(bases):
        c = rng.uniform(0.1, 1, size=(10, 3))
        train.append(c[:5] @ b)
        test.append(c[5:] @ b * rng.uniform(0.5, 3, size=(5, 1)))
        ytr += [k] * 5
        yte += [k] * 5
    return np.vstack(train), np.array(ytr), np.vstack(test), np.array(yte)


def test_linear_subspace_is_exact_on_3d_classes():
    xtr, ytr, xte, yte = _classes()
    clf = LinearSubspaceClassifier(dims=3).fit(xtr, ytr)
    assert np.array_equal(clf.predict(xte), yte)
    scores = clf.decision_function(xte)
    np.testing.assert_allclose(scores[np.arange(len(yte)), yte], 0.0, atol=1e-10)
    with pytest.raises(ValueError, match="needs at least"):
        LinearSubspaceClassifier(dims=6).fit(xtr, ytr)


def test_correlation_is_invariant_to_brightness_and_offset():
    xtr, ytr, _, _ = _classes(seed=1)
    clf = CorrelationClassifier().fit(xtr.reshape(-1, 10, 20), ytr)
    assert np.array_equal(clf.predict(3.0 * xtr + 7.0), ytr)  # (n, P) probes also accepted
    with pytest.raises(ValueError, match="pixels each"):
        clf.predict(xtr[:, :50])


def test_eigenfaces_nearest_neighbour_and_dropping_components():
    xtr, ytr, _, _ = _classes(seed=2)
    clf = EigenfacesClassifier(n_components=8).fit(xtr, ytr)
    assert np.array_equal(clf.predict(xtr * 2.0), ytr)  # unit-norm images: scale-free
    assert clf.components_.shape == (8, xtr.shape[1])
    drop = EigenfacesClassifier(n_components=8, drop_first=3).fit(xtr, ytr)
    full = EigenfacesClassifier(n_components=11).fit(xtr, ytr)
    np.testing.assert_allclose(np.abs(drop.components_), np.abs(full.components_[3:]), atol=1e-8)
    with pytest.raises(ValueError, match="drop_first \\+ n_components must be"):
        EigenfacesClassifier(n_components=30).fit(xtr, ytr)
    with pytest.raises(ValueError, match="not fitted"):
        EigenfacesClassifier().predict(xtr)
