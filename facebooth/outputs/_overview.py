"""Overview pictures of captures: the lit frames beside the normal map."""

from __future__ import annotations

import cv2
import numpy as np

from facebooth.outputs._images import normals_to_rgb


def frames_overview(
    frames: np.ndarray, normals: np.ndarray | None = None, *, labels=None
) -> np.ndarray:
    """A uint8 RGB mosaic: each lit frame (n, H, W), then the normal map (H, W, 3) if given.

    Frames are scaled together (to their joint 99.5th percentile) so that their relative
    brightness shows.
    """
    frames = np.asarray(frames, dtype=np.float32)
    top = float(np.percentile(frames, 99.5)) or 1.0
    tiles = []
    for i, f in enumerate(frames):
        grey = np.clip(f / top * 255.0, 0, 255).astype(np.uint8)
        tile = np.repeat(grey[..., None], 3, axis=2)
        if labels is not None:
            cv2.putText(
                tile, str(labels[i]), (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 0), 2
            )
        tiles.append(tile)
    if normals is not None:
        tile = normals_to_rgb(normals)
        cv2.putText(tile, "normals", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        tiles.append(tile)
    return mosaic(tiles, 3 if len(tiles) > 4 else 2)


def mosaic(tiles, cols: int) -> np.ndarray:
    """Equal-sized RGB tiles (h, w, 3) row by row, ``cols`` to a row; black where none."""
    h, w, _ = tiles[0].shape
    rows = -(-len(tiles) // cols)
    out = np.zeros((rows * h, cols * w, 3), dtype=np.uint8)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return out
