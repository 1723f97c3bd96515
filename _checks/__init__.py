"""Input checks shared by every package (capture, reconstruct, recognition, gallery_db, facebooth).

Every public function of those packages validates its inputs with these helpers, so that
messages read the same everywhere: they name the parameter, say what was expected and
what came.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def float_dtype(*arrays) -> np.dtype:
    """Return the floating dtype used to compute on ``arrays``.

    float32 stays float32 when every input is float32; float16 and integer inputs are
    promoted to float64 (float32 computations on 16-bit integer frames lose digits that
    matter for shading fits). This is the one dtype policy of the pure packages.
    """
    dtypes = [np.asarray(a).dtype for a in arrays]
    if dtypes and all(dt == np.float32 for dt in dtypes):
        return np.dtype(np.float32)
    return np.dtype(np.float64)


def check_option(name: str, value, allowed: Iterable[str]) -> str:
    """Check that string option ``name`` is one of ``allowed`` and return it."""
    allowed = tuple(allowed)
    if value not in allowed:
        choices = ", ".join(repr(a) for a in allowed)
        raise ValueError(f"{name} must be one of {choices}; got {value!r}")
    return value


def check_array(name: str, value, *, ndim=None, shape=None, finite=False, dtype=None) -> np.ndarray:
    """Convert ``value`` to an ndarray and check its dimensions and shape.

    Parameters
    ----------
    name : str
        Parameter name used in the error message.
    value : array_like
        The input.
    ndim : int or tuple of int, optional
        Allowed numbers of dimensions.
    shape : tuple, optional
        Expected shape; ``None`` entries match any length.
    finite : bool
        Refuse NaN and infinite values.
    dtype : dtype, optional
        Convert to this dtype.
    """
    arr = np.asarray(value, dtype=dtype)
    if ndim is not None:
        allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
        if arr.ndim not in allowed:
            want = " or ".join(f"{d}-D" for d in allowed)
            raise ValueError(
                f"{name} must be a {want} array; got a {arr.ndim}-D array of shape {arr.shape}"
            )
    if shape is not None:
        ok = len(shape) == arr.ndim and all(
            s is None or s == a for s, a in zip(shape, arr.shape, strict=False)
        )
        if not ok:
            want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name} must have shape {want}; got {arr.shape}")
    if finite and arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
        raise ValueError(
            f"{name} must be finite; it holds {int(np.sum(~np.isfinite(arr)))} NaN or infinite values"
        )
    return arr


def check_same_shape(**arrays) -> None:
    """Check that every keyword array has the same shape (its leading image axes)."""
    items = [(k, np.shape(v)) for k, v in arrays.items() if v is not None]
    if not items:
        return
    ref_name, ref_shape = items[0]
    for k, s in items[1:]:
        if s != ref_shape:
            raise ValueError(f"{k} must have the same shape as {ref_name} {ref_shape}; got {s}")


def check_normals(name: str, normals, *, allow_nan=True) -> np.ndarray:
    """Check a normal map of shape (H, W, 3) and return it as a float array.

    NaN marks pixels without a normal when ``allow_nan`` is true.
    """
    arr = check_array(name, normals, ndim=3)
    if arr.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (H, W, 3); got {arr.shape}")
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be numeric; got dtype {arr.dtype}")
    arr = arr.astype(float_dtype(arr), copy=False)
    if not allow_nan and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    if np.any(np.isinf(arr)):
        raise ValueError(f"{name} holds infinite values")
    return arr


def check_mask(name: str, mask, shape) -> np.ndarray:
    """Check a boolean mask of image ``shape`` (H, W); ``None`` means all pixels."""
    if mask is None:
        return np.ones(shape, dtype=bool)
    arr = np.asarray(mask)
    if arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}; got {arr.shape}")
    if arr.dtype != bool:
        if arr.dtype.kind not in "iuf" or not np.all((arr == 0) | (arr == 1)):
            raise ValueError(f"{name} must be boolean (or 0/1); got dtype {arr.dtype}")
        arr = arr.astype(bool)
    return arr
