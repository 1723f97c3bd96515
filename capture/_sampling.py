"""Interpolated samples of an image at arbitrary points, by ``cv2.remap``.

The registration's solver and the synthetic booth's renderer both sample images at
scattered (column, row) points. ``cv2.remap`` is the fast sampler, but it takes 2-D
maps of fewer than ``SHRT_MAX`` (32767) columns and rows, so scattered points are laid
out as rows of a fixed width first. OpenCV's vectorised and scalar paths can differ in
the last bit depending on a point's place in its row, so the width is part of the
result: each caller keeps the width it has always used.
"""

from __future__ import annotations

import cv2
import numpy as np

_MAX_MAP_SIDE = 32767  # cv2.remap wants 2-D maps under SHRT_MAX
_PAD_COORDINATE = -10.0  # where padding points sample (outside the image)


def remap_points(
    image: np.ndarray,
    cols,
    rows,
    *,
    interpolation: int = cv2.INTER_LINEAR,
    border_mode: int = cv2.BORDER_CONSTANT,
    border_value: float = 0.0,
    row_width: int = 1024,
) -> np.ndarray:
    """Samples of ``image`` at (column, row) coordinates of any shape.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        The image to sample (a dtype ``cv2.remap`` takes, e.g. float32).
    cols, rows : ndarray of shape S
        Column and row coordinates of the points; converted to float32 (as
        ``cv2.remap``'s maps).
    interpolation : int
        OpenCV interpolation flag (``cv2.INTER_LINEAR``, ``cv2.INTER_NEAREST``, ...).
    border_mode : int
        OpenCV border mode for points outside the image.
    border_value : float
        Value outside the image with ``cv2.BORDER_CONSTANT``.
    row_width : int
        Points per row when the points are not a 2-D map that ``cv2.remap`` takes
        as it is (the last row is padded with points outside the image).

    Returns
    -------
    ndarray of shape S
        The samples, of ``image``'s dtype.
    """
    cols = np.asarray(cols)
    rows = np.asarray(rows)
    if cols.ndim == 2 and max(cols.shape) < _MAX_MAP_SIDE:
        return _remap(image, cols, rows, interpolation, border_mode, border_value)
    n = cols.size
    pad = (-n) % row_width

    def laid_out(coords):
        padding = np.full(pad, _PAD_COORDINATE, dtype=coords.dtype)
        return np.concatenate([coords.ravel(), padding]).reshape(-1, row_width)

    out = _remap(image, laid_out(cols), laid_out(rows), interpolation, border_mode, border_value)
    return out.ravel()[:n].reshape(cols.shape)


def _remap(image, cols, rows, interpolation, border_mode, border_value) -> np.ndarray:
    """``cv2.remap`` of ``image`` with 2-D maps ``cols`` and ``rows``."""
    return cv2.remap(
        image,
        cols.astype(np.float32),
        rows.astype(np.float32),
        interpolation=interpolation,
        borderMode=border_mode,
        borderValue=float(border_value),
    )
