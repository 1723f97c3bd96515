"""Image-based face recognisers that the illumination cones are compared with.

All take images on one grid (n, H, W) or vectors (n, P) and labels, scikit-learn style:
``fit(images, labels)`` returns self, ``predict(images)`` returns labels and
``decision_function`` scores of shape (n, n_classes) (higher is closer).

- :class:`CorrelationClassifier`: nearest neighbour after normalising each image to zero
  mean and unit norm (normalised correlation).
- :class:`EigenfacesClassifier`: nearest neighbour in the space of the leading principal
  components of the (unit-norm) training images (Turk and Pentland 1991), optionally
  without the first components, which mostly code the lighting (``drop_first=3``).
- :class:`LinearSubspaceClassifier`: nearest per-class linear subspace of dimension 3
  fitted to the class's training images (the Lambertian images without shadows of one
  face span 3 dimensions; Shashua 1992, Belhumeur et al. 1997).
"""

from __future__ import annotations

import numpy as np

from _checks import check_array


def _vectors(name, images):
    x = check_array(name, images, ndim=(2, 3), finite=True)
    if x.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be numeric; got dtype {x.dtype}")
    return x.reshape(len(x), -1).astype(np.float64)


def _labels(labels, n):
    y = np.asarray(labels)
    if y.shape != (n,):
        raise ValueError(f"labels must have shape ({n},); got {y.shape}")
    return y


def _unit(v):
    norm = np.linalg.norm(v, axis=1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


class _Base:
    def _check_fitted(self):
        if not hasattr(self, "classes_"):
            raise ValueError(f"this {type(self).__name__} is not fitted yet; call fit first")

    def _check_probe(self, images):
        x = _vectors("images", images)
        if x.shape[1] != self.n_features_:
            raise ValueError(f"images must have {self.n_features_} pixels each; got {x.shape[1]}")
        return x

    def predict(self, images) -> np.ndarray:
        """Labels of shape (n,) of the best-scoring class."""
        scores = self.decision_function(images)
        return self.classes_[np.argmax(scores, axis=1)]


class CorrelationClassifier(_Base):
    """Nearest neighbour by normalised correlation.

    Attributes
    ----------
    classes_ : ndarray of shape (n_classes,)
    templates_ : ndarray of shape (n_train, P)
        Zero-mean, unit-norm training images.
    """

    def fit(self, images, labels):
        """Store the normalised training images (n, H, W) or (n, P) and their labels."""
        x = _vectors("images", images)
        y = _labels(labels, len(x))
        self.n_features_ = x.shape[1]
        self.templates_ = _unit(x - x.mean(axis=1, keepdims=True))
        self.classes_, self._index = np.unique(y, return_inverse=True)
        return self

    def decision_function(self, images) -> np.ndarray:
        """Best correlation with each class's training images, shape (n, n_classes)."""
        self._check_fitted()
        x = self._check_probe(images)
        corr = _unit(x - x.mean(axis=1, keepdims=True)) @ self.templates_.T
        out = np.full((len(x), len(self.classes_)), -np.inf)
        for k in range(len(self.classes_)):
            out[:, k] = corr[:, self._index == k].max(axis=1)
        return out


class EigenfacesClassifier(_Base):
    """Nearest neighbour in an Eigenface space.

    Parameters
    ----------
    n_components : int
        Principal components kept (after dropping ``drop_first``).
    drop_first : int
        Leading components discarded (3 removes much of the lighting variation).

    Attributes
    ----------
    mean_ : ndarray of shape (P,)
    components_ : ndarray of shape (n_components, P)
    projections_ : ndarray of shape (n_train, n_components)
    classes_ : ndarray of shape (n_classes,)
    """

    def __init__(self, n_components=20, drop_first=0):
        self.n_components = n_components
        self.drop_first = drop_first

    def fit(self, images, labels):
        """Fit the components to the unit-norm training images and store their projections."""
        x = _unit(_vectors("images", images))
        y = _labels(labels, len(x))
        if int(self.n_components) < 1 or int(self.drop_first) < 0:
            raise ValueError(
                "n_components must be >= 1 and drop_first >= 0; got "
                f"{self.n_components!r} and {self.drop_first!r}"
            )
        stop = int(self.drop_first) + int(self.n_components)
        if stop > min(x.shape) - 1:
            raise ValueError(
                f"drop_first + n_components must be < {min(x.shape)} for {len(x)} training "
                f"images of {x.shape[1]} pixels; got {stop}"
            )
        self.n_features_ = x.shape[1]
        self.mean_ = x.mean(axis=0)
        _, _, vt = np.linalg.svd(x - self.mean_, full_matrices=False)
        self.components_ = vt[int(self.drop_first) : stop]
        self.projections_ = (x - self.mean_) @ self.components_.T
        self.classes_, self._index = np.unique(y, return_inverse=True)
        return self

    def decision_function(self, images) -> np.ndarray:
        """Minus the distance to the nearest training image of each class, shape (n, n_classes)."""
        self._check_fitted()
        x = _unit(self._check_probe(images))
        p = (x - self.mean_) @ self.components_.T
        d2 = (
            np.sum(p * p, axis=1)[:, None]
            - 2 * p @ self.projections_.T
            + np.sum(self.projections_**2, axis=1)[None]
        )
        out = np.full((len(x), len(self.classes_)), -np.inf)
        for k in range(len(self.classes_)):
            out[:, k] = -np.sqrt(np.maximum(d2[:, self._index == k].min(axis=1), 0.0))
        return out


class LinearSubspaceClassifier(_Base):
    """Nearest per-class linear subspace fitted to the training images.

    Parameters
    ----------
    dims : int
        Subspace dimension per class (3 for the Lambertian linear subspace).

    Attributes
    ----------
    bases_ : ndarray of shape (n_classes, P, dims)
        Orthonormal bases (leading left singular vectors of each class's images).
    classes_ : ndarray of shape (n_classes,)
    """

    def __init__(self, dims=3):
        self.dims = dims

    def fit(self, images, labels):
        """Fit one subspace per class to its training images."""
        x = _vectors("images", images)
        y = _labels(labels, len(x))
        self.n_features_ = x.shape[1]
        self.classes_, index = np.unique(y, return_inverse=True)
        bases = []
        for k in range(len(self.classes_)):
            xk = x[index == k]
            if len(xk) < int(self.dims):
                raise ValueError(
                    f"class {self.classes_[k]!r} has {len(xk)} training images; "
                    f"dims={self.dims} needs at least as many"
                )
            u, _, _ = np.linalg.svd(xk.T, full_matrices=False)
            bases.append(u[:, : int(self.dims)])
        self.bases_ = np.stack(bases)
        return self

    def decision_function(self, images) -> np.ndarray:
        """Minus the relative distance to each class's subspace, shape (n, n_classes)."""
        self._check_fitted()
        x = _unit(self._check_probe(images))
        out = np.empty((len(x), len(self.classes_)))
        for k, u in enumerate(self.bases_):
            out[:, k] = -np.linalg.norm(x - (x @ u) @ u.T, axis=1)
        return out
