"""The estimator protocol of the descriptors and matchers (``recognition._estimator``)."""

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.exceptions import NotFittedError

from recognition import NormalMapDescriptor, WithinScatterMatcher
from recognition._estimator import Estimator, check_fitted


class _Toy(Estimator):
    def __init__(self, alpha=1.0, inner=None):
        self.alpha = alpha
        self.inner = inner

    def fit(self, X):
        self.mean_ = np.mean(X)
        return self


def test_params_are_the_init_keywords_nested_ones_included():
    toy = _Toy(alpha=2.0, inner=WithinScatterMatcher(shrinkage=0.2))
    params = toy.get_params()
    assert params["alpha"] == 2.0 and params["inner__shrinkage"] == 0.2
    assert set(toy.get_params(deep=False)) == {"alpha", "inner"}
    assert toy.set_params(alpha=3.0) is toy and toy.alpha == 3.0
    with pytest.raises(ValueError, match="'beta' must be a parameter of _Toy"):
        toy.set_params(beta=1)
    assert repr(_Toy(alpha=0.5)) == "_Toy(alpha=0.5, inner=None)"


def test_scikit_learn_clones_them_unfitted_with_equal_params():
    d = NormalMapDescriptor(n_components=7, lda=False, coverage=0.6)
    c = clone(d)
    assert c is not d and c.get_params() == d.get_params()
    toy = _Toy(alpha=4.0).fit([1.0, 3.0])
    copy = clone(toy)
    assert copy.alpha == 4.0 and not hasattr(copy, "mean_")


def test_check_fitted_raises_scikit_learns_error_until_fit():
    toy = _Toy()
    with pytest.raises(NotFittedError, match="This _Toy instance is not fitted yet"):
        check_fitted(toy)
    with pytest.raises(NotFittedError):
        check_fitted(toy, "mean_")
    toy.fit([1.0])
    check_fitted(toy)
    check_fitted(toy, "mean_")
    with pytest.raises(NotFittedError):
        check_fitted(toy, "scale_")
