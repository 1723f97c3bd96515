"""Flatbed-scanner capture: read four rotated scans and register them by a checkerboard.

The object sits in a clamp with a glued checkerboard and is scanned four times, turned by
about 0, 90, 180 and 270 degrees (Pan and Skala, "Normal map acquisition of nearly flat
objects using a flatbed scanner"). Each scan's board corners are found with sub-pixel
refinement, matched to the first scan's, and a rigid motion is solved by the SVD
(Procrustes) solution with the reflection guard; the scans are warped onto the first and
cropped to a region of interest.

Pixel coordinates here are (column, row) with pixel centres at integers, as OpenCV uses.
Angles are reported in the project's geometric frame (x right, y up, so y = -row):
``rotations_deg[k]`` is the counterclockwise turn of the clamp from the first scan to
scan k.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "RegisteredScans",
    "find_checkerboard",
    "procrustes",
    "read_scan",
    "register_scans",
    "write_scan",
]

_LUMA = (0.299, 0.587, 0.114)  # R, G, B


def read_scan(path, *, gamma: float = 1.0) -> np.ndarray:
    """Read one scan as intensity in [0, 1].

    Any format OpenCV reads (PNG, TIFF, JPEG, BMP, PNM, ...), 8 or 16 bits per channel.
    Colour is converted with I = 0.299 R + 0.587 G + 0.114 B; an alpha channel is dropped.

    Parameters
    ----------
    path : str or Path
    gamma : float
        Scans saved with a tone curve are made linear by raising each channel (in [0, 1])
        to ``gamma`` before the colour conversion (about 2.2 for sRGB-encoded scans; 1,
        the default, for linear scans such as 16-bit scans without colour correction).

    Returns
    -------
    image : ndarray of shape (H, W)
        float32 intensity; 1 is the format's full scale.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scan not found: {path}")
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
    if raw is None:
        raise OSError(f"could not read {path} as an image (unsupported or damaged file)")
    if not gamma > 0:
        raise ValueError(f"gamma must be positive; got {gamma}")
    return _to_intensity(raw, name=str(path), gamma=float(gamma))


def _to_intensity(raw: np.ndarray, *, name: str, gamma: float = 1.0) -> np.ndarray:
    if raw.dtype == np.uint8:
        scale = 1.0 / 255.0
    elif raw.dtype == np.uint16:
        scale = 1.0 / 65535.0
    elif raw.dtype.kind == "f":
        scale = 1.0
    else:
        raise ValueError(f"{name}: unsupported pixel type {raw.dtype}")
    img = raw.astype(np.float32) * np.float32(scale)
    if gamma != 1.0:
        img = np.power(np.clip(img, 0.0, None), np.float32(gamma))
    if img.ndim == 3:
        if img.shape[2] not in (3, 4):
            raise ValueError(f"{name}: expected 1, 3 or 4 channels; got {img.shape[2]}")
        b, g, r = img[..., 0], img[..., 1], img[..., 2]  # OpenCV reads BGR(A)
        img = _LUMA[0] * r + _LUMA[1] * g + _LUMA[2] * b
    elif img.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D or colour image; got shape {img.shape}")
    return np.ascontiguousarray(img, dtype=np.float32)


def write_scan(path, image: np.ndarray) -> Path:
    """Write an intensity image in [0, 1] as a 16-bit grey PNG (NaN becomes 0)."""
    path = Path(path)
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W); got {img.shape}")
    img = np.where(np.isfinite(img), img, 0.0)
    data = np.round(np.clip(img, 0.0, 1.0) * 65535.0).astype(np.uint16)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, buf = cv2.imencode(".png", data)
    if not ok:
        raise OSError(f"could not encode PNG for {path}")
    path.write_bytes(buf.tobytes())
    return path


# ---------------------------------------------------------------------------------------
# Checkerboard corners


def _to_uint8(image: np.ndarray) -> np.ndarray:
    finite = np.isfinite(image)
    if not finite.any():
        return np.zeros(image.shape, dtype=np.uint8)
    lo, hi = (float(v) for v in np.percentile(image[finite], [0.5, 99.5]))
    scale = 255.0 / (hi - lo) if hi > lo else 1.0
    out = np.where(finite, (image - lo) * scale, 0.0)
    return np.clip(out, 0, 255).astype(np.uint8)


def find_checkerboard(
    image: np.ndarray, pattern_size=(9, 6), *, max_detect_side: int = 1200
) -> np.ndarray:
    """Find the inner corners of a checkerboard with sub-pixel accuracy.

    The board is detected on a copy reduced to at most ``max_detect_side`` pixels (large
    scans take seconds otherwise) by OpenCV's classic detector, with the sector-based
    detector as the second try; every corner is then refined on the full-resolution
    image by ``cv2.cornerSubPix``.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Intensity image.
    pattern_size : tuple of int
        Inner corners per row and per column of the board, (columns, rows).
    max_detect_side : int
        Longest side of the image used for the coarse detection.

    Returns
    -------
    corners : ndarray of shape (rows, columns, 2)
        Pixel coordinates (column, row) in the detector's order; their ordering on the
        board is resolved by :func:`register_scans`.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"image must have shape (H, W); got {img.shape}")
    cols, rows = _check_pattern(pattern_size)
    H, W = img.shape
    factor = max(1.0, max(H, W) / float(max_detect_side))
    if factor > 1.0:
        size = (max(1, round(W / factor)), max(1, round(H / factor)))
        small = _to_uint8(cv2.resize(_zero_nan(img), size, interpolation=cv2.INTER_AREA))
    else:
        small = _to_uint8(img)
    found, corners = cv2.findChessboardCorners(
        small, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        found, corners = cv2.findChessboardCornersSB(
            small, (cols, rows), flags=cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE
        )
    if not found or corners is None or len(corners) != cols * rows:
        raise ValueError(
            f"no checkerboard with {cols}x{rows} inner corners found in the image of shape "
            f"{img.shape}; check pattern_size (inner corners, columns x rows) and that the "
            "whole board with a white margin is in the scan"
        )
    pts = corners.reshape(-1, 2).astype(np.float64)
    if factor > 1.0:  # pixel centres: u_full = (u_small + 0.5) * f - 0.5
        pts = (pts + 0.5) * np.array([W / small.shape[1], H / small.shape[0]]) - 0.5
    grid = pts.reshape(rows, cols, 2)
    # refinement window: a third of the square's side, in full-resolution pixels
    step = np.median(
        np.concatenate(
            [
                np.linalg.norm(np.diff(grid, axis=0), axis=-1).ravel(),
                np.linalg.norm(np.diff(grid, axis=1), axis=-1).ravel(),
            ]
        )
    )
    half = int(np.clip(step / 3.0, 3, 40))
    # refine on a crop around the board (the whole scan need not be copied)
    pad = 2 * half + 4
    x0 = int(max(0, np.floor(pts[:, 0].min()) - pad))
    y0 = int(max(0, np.floor(pts[:, 1].min()) - pad))
    x1 = int(min(W, np.ceil(pts[:, 0].max()) + pad + 1))
    y1 = int(min(H, np.ceil(pts[:, 1].max()) + pad + 1))
    crop = np.ascontiguousarray(_zero_nan(img[y0:y1, x0:x1]), dtype=np.float32)
    # a slight blur first: on sharp, box-filtered edges the gradient estimate is biased by
    # the edge's sub-pixel phase (about 0.08 px on axis-aligned boards); a Gaussian of 1.5 px
    # (and up to 4 % of the square on large boards) takes most of that bias away
    crop = cv2.GaussianBlur(crop, (0, 0), float(np.clip(0.04 * step, 1.5, 4.0)))
    refined = cv2.cornerSubPix(
        crop,
        np.ascontiguousarray((pts - [x0, y0]).reshape(-1, 1, 2), dtype=np.float32),
        (half, half),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4),
    )
    return refined.reshape(rows, cols, 2).astype(np.float64) + [x0, y0]


def _zero_nan(img: np.ndarray) -> np.ndarray:
    """``img`` with NaN (pixels without a value) set to 0; no copy when there are none."""
    bad = np.isnan(img)
    return np.where(bad, np.float32(0), img) if bad.any() else img


def _check_pattern(pattern_size):
    try:
        cols, rows = (int(v) for v in pattern_size)
    except (TypeError, ValueError):
        raise ValueError(
            f"pattern_size must be (columns, rows) of inner corners; got {pattern_size!r}"
        ) from None
    if cols < 2 or rows < 2:
        raise ValueError(f"pattern_size must have at least 2 corners each way; got {pattern_size}")
    return cols, rows


# ---------------------------------------------------------------------------------------
# Rigid motion


def procrustes(source, target):
    """The rigid motion (rotation and translation) that best maps ``source`` onto ``target``.

    Least squares over the point pairs, solved by the SVD of the cross-covariance
    (Kabsch/Procrustes). The reflection guard flips the sign of the last singular
    direction when the best orthogonal map would be a mirror, so the result is always a
    proper rotation; mirrored point sets therefore give a large residual instead of a
    reflection.

    Parameters
    ----------
    source, target : ndarray of shape (N, 2)
        Corresponding points (N >= 2).

    Returns
    -------
    rotation : ndarray of shape (2, 2)
        Proper rotation (determinant +1).
    translation : ndarray of shape (2,)
        ``target ~ source @ rotation.T + translation``.
    rms : float
        Root-mean-square distance between the mapped source and the target.
    """
    src = np.asarray(source, dtype=np.float64)
    dst = np.asarray(target, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 2:
        raise ValueError(f"source must have shape (N, 2); got {src.shape}")
    if dst.shape != src.shape:
        raise ValueError(f"target must have the same shape as source {src.shape}; got {dst.shape}")
    if src.shape[0] < 2:
        raise ValueError(f"source must hold at least 2 points; got {src.shape[0]}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst))):
        raise ValueError("source and target must be finite")
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s)  # sum of d s^T
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    if d == 0:
        d = 1.0
    rotation = u @ np.diag([1.0, d]) @ vt
    translation = mu_d - rotation @ mu_s
    resid = src @ rotation.T + translation - dst
    rms = float(np.sqrt(np.mean(np.sum(resid * resid, axis=1))))
    return rotation, translation, rms


def _pixel_angle_to_xy_deg(rotation: np.ndarray) -> float:
    """The xy-frame counterclockwise turn (degrees) of a pixel-frame map scan k -> scan 0.

    A turn by theta of the clamp (scan 0 -> scan k, xy frame) maps scan-k pixels back to
    scan-0 pixels by the pixel-frame rotation of angle +theta (the row flip turns the
    inverse -theta into +theta).
    """
    return float(np.degrees(math.atan2(rotation[1, 0], rotation[0, 0])))


# ---------------------------------------------------------------------------------------
# Registration


@dataclass(frozen=True)
class RegisteredScans:
    """Four scans warped onto the first and cropped to the region of interest.

    Attributes
    ----------
    scans : ndarray of shape (4, h, w)
        float32 intensities in the first scan's frame, cropped; NaN where a scan does not
        cover the pixel.
    mask : ndarray of shape (h, w)
        True where all four scans have a value and the pixel is off the checkerboard.
    rotations_deg : ndarray of shape (4,)
        Counterclockwise turn of the clamp from the first scan to scan k in the x-right,
        y-up frame (degrees); this is what the photometric solve needs.
    transforms : ndarray of shape (4, 2, 3)
        Affine maps ``[A | b]`` from full-size pixel coordinates (column, row) of scan k to
        those of the first scan.
    corner_residual_px : ndarray of shape (4,)
        RMS distance (pixels) between each scan's mapped corners and the first scan's;
        0 for the first scan.
    corner_residual_rms_px : float
        RMS over the corners of scans 1-3 together.
    roi : tuple of int
        (x, y, w, h) of the crop in the first scan's pixels (x = column, y = row).
    corners : ndarray of shape (4, rows, columns, 2)
        The matched board corners of each scan in its own pixels, in the first scan's
        order.
    board_mask : ndarray of shape (h, w)
        True on the checkerboard (its corners' hull grown by two squares) inside the crop.
    """

    scans: np.ndarray
    mask: np.ndarray
    rotations_deg: np.ndarray
    transforms: np.ndarray
    corner_residual_px: np.ndarray
    corner_residual_rms_px: float
    roi: tuple[int, int, int, int]
    corners: np.ndarray
    board_mask: np.ndarray


def _grid_symmetries(grid: np.ndarray):
    """All re-orderings of a corner grid (rows, cols, 2) that keep its shape."""
    out = [grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]]
    if grid.shape[0] == grid.shape[1]:
        t = grid.transpose(1, 0, 2)
        out += [t, t[::-1, ::-1], t[::-1, :], t[:, ::-1]]
    return [np.ascontiguousarray(g) for g in out]


def _first_cell_is_dark(image: np.ndarray, grid: np.ndarray) -> bool:
    """Is the board cell between the first two rows and columns of ``grid`` the darker?

    Compares the mean intensity near the centre of cell (0, 0) with that of cell (0, 1)
    (its neighbour, of the other colour).
    """

    def cell_mean(r, c):
        quad = grid[r : r + 2, c : c + 2].reshape(4, 2)
        centre = quad.mean(axis=0)
        pts = centre + 0.25 * (quad - centre)  # a small quad inside the cell
        vals = []
        for p in np.vstack([centre[None], pts]):
            x, y = int(round(p[0])), int(round(p[1]))
            if 0 <= y < image.shape[0] and 0 <= x < image.shape[1]:
                vals.append(float(image[y, x]))
        return float(np.nanmean(vals)) if vals else np.nan

    return cell_mean(0, 0) < cell_mean(0, 1)


def _largest_rectangle(valid: np.ndarray) -> tuple[int, int, int, int]:
    """Largest axis-aligned all-True rectangle of a boolean grid: (x, y, w, h)."""
    rows, cols = valid.shape
    heights = np.zeros(cols, dtype=np.int64)
    best = (0, 0, 0, 0)
    best_area = 0
    for r in range(rows):
        heights = np.where(valid[r], heights + 1, 0)
        stack: list[int] = []
        hs = heights.tolist() + [0]
        for c, h in enumerate(hs):
            while stack and hs[stack[-1]] >= h:
                top = stack.pop()
                height = hs[top]
                left = stack[-1] + 1 if stack else 0
                area = height * (c - left)
                if area > best_area:
                    best_area = area
                    best = (left, r - height + 1, c - left, height)
            stack.append(c)
    return best


def _auto_roi(valid: np.ndarray, block: int) -> tuple[int, int, int, int]:
    H, W = valid.shape
    hb, wb = H // block, W // block
    if hb == 0 or wb == 0:
        raise ValueError("the scans are too small to find a region of interest")
    coarse = valid[: hb * block, : wb * block].reshape(hb, block, wb, block).all(axis=(1, 3))
    x, y, w, h = _largest_rectangle(coarse)
    if w * h == 0:
        raise ValueError("no region covered by all four scans lies off the checkerboard; give roi")
    return x * block, y * block, w * block, h * block


def _content_agreement(images, motions, board_outline) -> float:
    """Mean correlation, off the board, of scans 1-3 warped by ``motions`` with scan 0.

    Computed on copies reduced to about 256 pixels; each scan's mean and contrast are
    removed, so the changing light matters little next to the object's outline and
    texture.
    """
    H, W = images[0].shape
    f = max(1.0, max(H, W) / 256.0)
    size = (max(8, round(W / f)), max(8, round(H / f)))
    sx, sy = size[0] / W, size[1] / H
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    small0 = cv2.resize(_zero_nan(images[0]), size, interpolation=cv2.INTER_AREA)
    board = np.zeros(small0.shape, np.uint8)
    corners = (board_outline + 0.5) * [sx, sy] - 0.5
    cv2.fillConvexPoly(board, np.round(corners).astype(np.int32), 1)
    board = cv2.dilate(board, np.ones((3, 3), np.uint8)).astype(bool)
    scores = []
    for k in range(1, len(images)):
        rot, trans = motions[k]
        M = np.eye(3)
        M[:2, :2] = rot
        M[:2, 2] = trans
        Ms = S @ M @ np.linalg.inv(S)
        small = cv2.resize(_zero_nan(images[k]), size, interpolation=cv2.INTER_AREA)
        warped = cv2.warpAffine(
            small, Ms[:2], size, flags=cv2.INTER_LINEAR, borderValue=float("nan")
        )
        ok = np.isfinite(warped) & ~board
        if ok.sum() < 16:
            scores.append(-1.0)
            continue
        a = small0[ok] - small0[ok].mean()
        b = warped[ok] - warped[ok].mean()
        denom = float(np.sqrt(np.sum(a * a) * np.sum(b * b)))
        scores.append(float(np.sum(a * b) / denom) if denom > 0 else -1.0)
    return float(np.mean(scores))


def register_scans(
    scans,
    *,
    pattern_size=(9, 6),
    roi="auto",
    interpolation: str = "cubic",
    max_corner_residual_px: float = 1.0,
    max_detect_side: int = 1200,
) -> RegisteredScans:
    """Register four scans, turned by about 0, 90, 180 and 270 degrees, onto the first.

    Parameters
    ----------
    scans : sequence of 4 ndarrays of shape (H, W)
        Intensity scans, all the same size, in the order of the turns (both turning
        directions are accepted).
    pattern_size : tuple of int
        Inner corners of the board, (columns, rows).
    roi : "auto", "full" or tuple of int
        ``"auto"``: the largest axis-aligned rectangle covered by all four warped scans and
        off the board (its corners' hull grown by two squares); ``"full"``: the whole first scan;
        or (x, y, w, h) in the first scan's pixels.
    interpolation : {"cubic", "linear"}
        Resampling used by the warp.
    max_corner_residual_px : float
        Refuse a registration whose corner RMS exceeds this (a mirrored or bent scan,
        or corners matched wrongly).
    max_detect_side : int
        See :func:`find_checkerboard`.

    Returns
    -------
    RegisteredScans
    """
    images = _check_scans(scans, interpolation)
    H, W = images[0].shape
    grids = []
    for k, img in enumerate(images):
        try:
            grids.append(find_checkerboard(img, pattern_size, max_detect_side=max_detect_side))
        except ValueError as exc:
            raise ValueError(f"scan {k}: {exc}") from None
    ref = grids[0]
    outline = _board_outline(ref)
    options = _rigid_candidates(images, grids)
    choice, sense = _turning_direction(options, images, outline)
    _check_turns(choice, sense, max_corner_residual_px)
    transforms = np.zeros((4, 2, 3))
    residuals = np.zeros(4)
    for k, (_, rot, trans, rms, _) in enumerate(choice):
        transforms[k, :, :2] = rot
        transforms[k, :, 2] = trans
        residuals[k] = rms
    # report each turn next to its nominal value (e.g. 269.8 rather than -90.2)
    rotations = np.array(
        [sense * 90.0 * k + _turn_error(c[0], sense * 90.0 * k) for k, c in enumerate(choice)]
    )
    rotations[0] = 0.0
    covered, board = _coverage_and_board((H, W), transforms, outline)
    x, y, w, h = _region_of_interest(roi, covered & ~board, (H, W))
    sl = (slice(y, y + h), slice(x, x + w))
    warped = _warp_crops(images, transforms, (x, y, w, h), interpolation)
    mask = covered[sl] & ~board[sl] & np.all(np.isfinite(warped), axis=0)
    matched = np.stack([c[4] for c in choice])
    mapped = [
        matched[k].reshape(-1, 2) @ transforms[k, :, :2].T + transforms[k, :, 2] for k in (1, 2, 3)
    ]
    all_res = np.concatenate([m - ref.reshape(-1, 2) for m in mapped])
    return RegisteredScans(
        scans=warped,
        mask=mask,
        rotations_deg=rotations,
        transforms=transforms,
        corner_residual_px=residuals,
        corner_residual_rms_px=float(np.sqrt(np.mean(np.sum(all_res**2, axis=1)))),
        roi=(x, y, w, h),
        corners=matched,
        board_mask=board[sl],
    )


def _check_scans(scans, interpolation) -> list[np.ndarray]:
    """The four scans as float32 (H, W) images of one size (and check ``interpolation``)."""
    if len(scans) != 4:
        raise ValueError(f"scans must hold 4 images (0, 90, 180, 270 degrees); got {len(scans)}")
    images = [np.asarray(s, dtype=np.float32) for s in scans]
    for k, img in enumerate(images):
        if img.ndim != 2:
            raise ValueError(f"scan {k} must have shape (H, W); got {img.shape}")
    for k, img in enumerate(images[1:], start=1):
        if img.shape != images[0].shape:
            raise ValueError(
                f"scan {k} must have the same shape as scan 0 {images[0].shape}; got {img.shape} "
                "(scan all four at the same resolution and scan area)"
            )
    if interpolation not in ("cubic", "linear"):
        raise ValueError(f"interpolation must be one of 'cubic', 'linear'; got {interpolation!r}")
    return images


def _board_outline(ref: np.ndarray) -> np.ndarray:
    """The board's outline (4, 2): the inner corners' grid extended by two squares.

    Two squares on every side: the board's outer squares and its white margin.
    """
    rows_n, cols_n = ref.shape[:2]
    du = (ref[0, -1] - ref[0, 0]) / (cols_n - 1)
    dv = (ref[-1, 0] - ref[0, 0]) / (rows_n - 1)
    return np.array(
        [
            ref[0, 0] - 2 * du - 2 * dv,
            ref[0, -1] + 2 * du - 2 * dv,
            ref[-1, -1] + 2 * du + 2 * dv,
            ref[-1, 0] - 2 * du + 2 * dv,
        ]
    )


def _rigid_candidates(images, grids) -> list[list[tuple]]:
    """For each scan: the re-orderings of its corners that fit a rigid motion onto the
    first scan's and show the same colours.

    Each candidate is (xy turn in degrees, rotation (2, 2), translation (2,), corner
    RMS, re-ordered grid); the first scan has only its own, the identity.
    """
    ref = grids[0]
    ref_dark = _first_cell_is_dark(images[0], ref)
    ref_pts = ref.reshape(-1, 2)
    step = float(np.median(np.linalg.norm(np.diff(ref, axis=1), axis=-1)))
    options = [[(0.0, np.eye(2), np.zeros(2), 0.0, ref)]]
    for k in range(1, 4):
        cands = []
        for g in _grid_symmetries(grids[k]):
            if g.shape != ref.shape:
                continue
            rot, trans, rms = procrustes(g.reshape(-1, 2), ref_pts)
            if rms > 0.25 * step:
                continue  # a mirror ordering: no rigid motion fits
            if _first_cell_is_dark(images[k], g) != ref_dark:
                continue
            cands.append((_pixel_angle_to_xy_deg(rot), rot, trans, rms, g))
        if not cands:
            raise ValueError(
                f"scan {k}: the checkerboard corners do not match the first scan's by a rigid "
                "motion (is the scan mirrored, or the board bent?)"
            )
        options.append(cands)
    return options


def _turn_error(angle: float, nominal: float) -> float:
    """``angle - nominal`` (degrees) wrapped to [-180, 180)."""
    return (angle - nominal + 180.0) % 360.0 - 180.0


def _turning_direction(options, images, outline):
    """Pick each scan's candidate for the turning direction that fits best.

    For each direction (``sense`` +1: counterclockwise turns of 90 k degrees, -1:
    clockwise), each scan's candidate nearest the nominal turn. Returns (the chosen
    candidate per scan, sense).
    """
    fits = []
    for sense in (1.0, -1.0):
        choice, total = [options[0][0]], 0.0
        for k in range(1, 4):
            nominal = sense * 90.0 * k
            c = min(options[k], key=lambda o, n=nominal: abs(_turn_error(o[0], n)))
            choice.append(c)
            total += abs(_turn_error(c[0], nominal))
        fits.append((total, choice, sense))
    fits.sort(key=lambda f: f[0])
    same = all(a[4] is b[4] for a, b in zip(fits[0][1], fits[1][1], strict=True))
    if not same and fits[1][0] - fits[0][0] < 45.0:
        # A board that looks the same after quarter (or half) turns fits both turning
        # directions; the object itself tells them apart: keep the direction whose warped
        # scans resemble the first scan off the board.
        fits.sort(key=lambda f: -_content_agreement(images, [c[1:3] for c in f[1]], outline))
    _, choice, sense = fits[0]
    return choice, sense


def _check_turns(choice, sense, max_corner_residual_px) -> None:
    """Refuse turns far from their nominal value, and corners that fit poorly."""
    for k in range(1, 4):
        dev = abs(_turn_error(choice[k][0], sense * 90.0 * k))
        if dev > 30.0:
            raise ValueError(
                f"scan {k} is turned by {choice[k][0]:.1f} degrees from scan 0; expected about "
                f"{sense * 90.0 * k:.0f} (give the scans in the order 0, 90, 180, 270 degrees)"
            )
        if choice[k][3] > max_corner_residual_px:
            raise ValueError(
                f"scan {k}: corner residual {choice[k][3]:.3f} px exceeds "
                f"max_corner_residual_px={max_corner_residual_px}"
            )


def _coverage_and_board(shape, transforms, outline):
    """Pixels (H, W) of the first scan where all four scans have a value, and the board's.

    A scan's frame is mapped into the first's less a two-pixel margin for the
    interpolation; the board is its ``outline``.
    """
    H, W = shape
    covered = np.ones((H, W), dtype=np.uint8)
    frame = np.array([[2, 2], [W - 3, 2], [W - 3, H - 3], [2, H - 3]], dtype=np.float64)
    for k in range(1, 4):
        poly = frame @ transforms[k, :, :2].T + transforms[k, :, 2]
        one = np.zeros((H, W), dtype=np.uint8)
        cv2.fillConvexPoly(one, np.round(poly * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        covered &= one
    board = np.zeros((H, W), dtype=np.uint8)
    cv2.fillConvexPoly(board, np.round(outline * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    return covered.astype(bool), board.astype(bool)


def _region_of_interest(roi, usable, shape) -> tuple[int, int, int, int]:
    """The crop (x, y, w, h) that ``roi`` asks for ("auto": the largest rectangle of
    ``usable`` pixels, "full", or a rectangle inside the first scan)."""
    H, W = shape
    if isinstance(roi, str):
        if roi == "auto":
            return _auto_roi(usable, block=max(1, int(math.ceil(max(H, W) / 256))))
        if roi == "full":
            return 0, 0, W, H
        raise ValueError(f"roi must be 'auto', 'full' or (x, y, w, h); got {roi!r}")
    try:
        x, y, w, h = (int(v) for v in roi)
    except (TypeError, ValueError):
        raise ValueError(f"roi must be 'auto', 'full' or (x, y, w, h); got {roi!r}") from None
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > W or y + h > H:
        raise ValueError(
            f"roi must lie inside the first scan of size {W}x{H} (width x height); "
            f"got x={x}, y={y}, w={w}, h={h}"
        )
    return x, y, w, h


def _warp_crops(images, transforms, roi, interpolation) -> np.ndarray:
    """The crop ``roi`` (x, y, w, h) of every scan in the first scan's frame, (4, h, w).

    Only the crop is warped: output pixel d samples scan k at inverse(M_k) (d + (x, y));
    NaN where a scan has no value.
    """
    x, y, w, h = roi
    flag = cv2.INTER_CUBIC if interpolation == "cubic" else cv2.INTER_LINEAR
    warped = np.empty((4, h, w), dtype=np.float32)
    warped[0] = images[0][y : y + h, x : x + w]
    for k in range(1, 4):
        a_inv = np.linalg.inv(transforms[k, :, :2])
        b_inv = -a_inv @ transforms[k, :, 2]
        inverse = np.hstack([a_inv, (a_inv @ np.array([x, y], float) + b_inv)[:, None]])
        warped[k] = cv2.warpAffine(
            images[k],
            inverse,
            (w, h),
            flags=flag | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=float("nan"),
        )
    return warped
