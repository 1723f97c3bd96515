"""The scikit-learn estimator protocol for the descriptors and matchers, without importing it.

The booth's identify loads a fitted descriptor and matcher and calls ``transform`` and
``score``: importing scikit-learn for its ``BaseEstimator`` costs that command a second
(it imports ``scipy.stats``, which builds its distributions' docstrings at import). So
the estimators implement the protocol themselves, the way scikit-learn's developer
guide allows for estimators outside it: parameters are the ``__init__`` keywords, stored
unchanged; ``get_params``/``set_params`` expose them (so :func:`sklearn.base.clone`
works); fitted attributes end with ``_``; an unfitted estimator raises scikit-learn's
``NotFittedError``, imported only then.
"""

from __future__ import annotations

import inspect


class Estimator:
    """Parameters from ``__init__``'s keywords: ``get_params``, ``set_params``, ``repr``."""

    @classmethod
    def _param_names(cls) -> list[str]:
        if cls.__init__ is object.__init__:
            return []
        params = inspect.signature(cls.__init__).parameters.values()
        for p in params:
            if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                raise TypeError(f"{cls.__name__}.__init__ must list its parameters; got *{p.name}")
        return sorted(p.name for p in params if p.name != "self")

    def get_params(self, deep: bool = True) -> dict:
        """The estimator's parameters (``deep``: also those of estimators among them)."""
        out = {}
        for name in self._param_names():
            value = getattr(self, name)
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{name}__{k}", v) for k, v in value.get_params().items())
            out[name] = value
        return out

    def set_params(self, **params):
        """Set parameters by name; returns ``self``."""
        valid = self._param_names()
        for name, value in params.items():
            if name not in valid:
                raise ValueError(
                    f"{name!r} must be a parameter of {type(self).__name__} "
                    f"(one of {', '.join(valid) or 'none'}); got {name!r}"
                )
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self.get_params(deep=False).items())
        return f"{type(self).__name__}({shown})"


def check_fitted(estimator, attribute: str | None = None) -> None:
    """Raise scikit-learn's ``NotFittedError`` unless ``estimator`` was fitted.

    Fitted means: ``attribute`` is set, or (without one) some attribute ending with ``_``
    is, as in :func:`sklearn.utils.validation.check_is_fitted`.
    """
    if attribute is not None:
        fitted = hasattr(estimator, attribute)
    else:
        fitted = any(k.endswith("_") and not k.startswith("__") for k in vars(estimator))
    if not fitted:
        from sklearn.exceptions import NotFittedError

        raise NotFittedError(
            f"This {type(estimator).__name__} instance is not fitted yet; call 'fit' "
            "with appropriate arguments before using this estimator."
        )
