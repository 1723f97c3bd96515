"""Face crop: where the face is in the (ambient-free) frames of a walker.

Two detectors, and the record of which one cropped:

- ``"haar"``: OpenCV's Haar cascade ``haarcascade_frontalface_alt`` (the Lienhart-Maydt
  detector of the booth) on the mean ambient-free image. The linear frames are turned
  into 8 bits by histogram equalisation of their float values (rank-based: booth frames
  are dark and back-lit scenes have bright windows, and a plain percentile stretch
  leaves the face in a few grey levels), after a light Gaussian smoothing and at about
  240 rows (on the 640x480 Yale B ambient frames of yaleB11-B28 this finds 16 of the 17
  faces, against 6 without the smoothing; the miss, yaleB15, is nearly black).
- ``"bright"``: the booth's lights fall off with the square of the distance, so the near
  subject is bright in the ambient-free frames and the background is not, whatever the
  face looks like. Otsu's threshold on the mean image, the connected component nearest
  the centre with enough area, and, for a head-and-shoulders silhouette, its head: the
  rows above the neck, where the component's width profile has its narrowest point
  below the head's widest row.

``"auto"`` tries Haar and falls back to the bright component, also when the Haar box does
not match the bright head (much narrower, or centred outside it: a face-like part); the
method that cropped and why the other failed are always recorded in the :class:`Crop`. When no method finds a face, a ValueError says so.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from _checks import check_array, check_option
from capture._frameset import FrameSet

DETECTORS = ("auto", "haar", "bright")
HAAR_CASCADE = "haarcascade_frontalface_alt.xml"
CROP_META_KEY = "crop"
MIN_FACE_FRACTION = 0.2
HAAR_ROWS = 240

_cascade_cache: dict[str, cv2.CascadeClassifier] = {}


@dataclass(frozen=True)
class Crop:
    """A face box in image pixels.

    Attributes
    ----------
    box : tuple of int
        Padded box ``(x, y, w, h)``: column and row of the top-left corner, width and
        height, clipped to the image.
    method : str
        ``"haar"`` or ``"bright"``: which detector cropped.
    score : float
        Haar: the cascade's level weight of the chosen detection (larger is surer);
        bright: the contrast of the component, its mean over the background's mean.
    raw_box : tuple of int
        The detector's box before padding.
    image_size : tuple of int
        (H, W) of the image the box refers to.
    pad : float
        Fraction of the raw box's width and height added on each side.
    attempts : dict
        What each tried detector reported (``"found"`` or why it failed).
    """

    box: tuple
    method: str
    score: float
    raw_box: tuple
    image_size: tuple
    pad: float
    attempts: dict = field(default_factory=dict)

    @property
    def slices(self) -> tuple[slice, slice]:
        """(row slice, column slice) of the box, for cropping any (..., H, W) array."""
        x, y, w, h = self.box
        return slice(y, y + h), slice(x, x + w)

    def to_dict(self) -> dict:
        return {
            "box": list(self.box),
            "method": self.method,
            "score": float(self.score),
            "raw_box": list(self.raw_box),
            "image_size": list(self.image_size),
            "pad": float(self.pad),
            "attempts": dict(self.attempts),
        }


def _mean_image(frames_ambient_free) -> np.ndarray:
    if isinstance(frames_ambient_free, FrameSet):
        fs = frames_ambient_free
        if fs.dark is not None:
            raise ValueError(
                "frames_ambient_free still holds its dark frame: subtract the ambient light "
                "(subtract_ambient) first, or the dark background is not dark"
            )
        arr = fs.frames
    else:
        arr = check_array("frames_ambient_free", frames_ambient_free, ndim=(2, 3), finite=True)
    if arr.dtype.kind not in "fiu":
        raise ValueError(f"frames_ambient_free must be numeric; got dtype {arr.dtype}")
    img = arr.astype(np.float32) if arr.ndim == 2 else arr.astype(np.float32).mean(axis=0)
    if min(img.shape) < 24:
        raise ValueError(f"frames_ambient_free must be at least 24x24 pixels; got {img.shape}")
    return img


def to_uint8_equalised(image) -> np.ndarray:
    """Histogram-equalise a float image by rank into 8 bits (shape (H, W), uint8)."""
    img = np.asarray(image, dtype=np.float64)
    flat = img.ravel()
    order = np.argsort(flat, kind="stable")
    ranks = np.empty(flat.size, dtype=np.float64)
    # Equal values share their mean rank, so flat regions stay flat.
    sorted_vals = flat[order]
    _, start, counts = np.unique(sorted_vals, return_index=True, return_counts=True)
    mean_rank = start + (counts - 1) / 2.0
    ranks[order] = np.repeat(mean_rank, counts)
    out = np.round(ranks / max(flat.size - 1, 1) * 255.0)
    return out.reshape(img.shape).astype(np.uint8)


def _cascade() -> cv2.CascadeClassifier:
    if HAAR_CASCADE not in _cascade_cache:
        path = cv2.data.haarcascades + HAAR_CASCADE
        clf = cv2.CascadeClassifier(path)
        if clf.empty():
            raise OSError(f"could not load OpenCV's Haar cascade {path}")
        _cascade_cache[HAAR_CASCADE] = clf
    return _cascade_cache[HAAR_CASCADE]


def _haar(image: np.ndarray):
    """Best Haar detection (x, y, w, h) and its score, or (None, reason)."""
    h, w = image.shape
    # Dark frames stretched by equalisation show their noise and quantisation as a grain
    # that hides faces from the cascade: smooth first (sigma ~2 px at 480 rows), and
    # detect at about 240 rows (faces in the booth are large; 4x fewer windows).
    short = min(h, w)
    smooth = cv2.GaussianBlur(image, (0, 0), max(1.0, 2.0 * short / 480.0))
    factor = 1.0
    if short >= 400:
        factor = HAAR_ROWS / short
        smooth = cv2.resize(
            smooth,
            (int(round(w * factor)), int(round(h * factor))),
            interpolation=cv2.INTER_AREA,
        )
    g8 = to_uint8_equalised(smooth)
    min_side = max(24, int(MIN_FACE_FRACTION * min(g8.shape)))
    boxes, _, weights = _cascade().detectMultiScale3(
        g8,
        scaleFactor=1.05,
        minNeighbors=3,
        minSize=(min_side, min_side),
        outputRejectLevels=True,
    )
    if len(boxes) == 0:
        return None, "no Haar detection"
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 4) / factor
    weights = np.asarray(weights, dtype=float).ravel()
    # The booth photographs one person, centred: prefer large, central, confident boxes.
    centre = np.array([w / 2.0, h / 2.0])
    mid = boxes[:, :2] + boxes[:, 2:] / 2.0
    dist = np.linalg.norm((mid - centre) / np.array([w, h]), axis=1)
    area = boxes[:, 2] * boxes[:, 3] / float(w * h)
    rank = area * np.exp(-4.0 * dist**2) * (1.0 + np.maximum(weights, 0.0))
    best = int(np.argmax(rank))
    return tuple(int(round(v)) for v in boxes[best]), float(weights[best])


def _bright(image: np.ndarray, min_area: float):
    """Head box of the central bright component and its contrast, or (None, reason)."""
    h, w = image.shape
    hi = float(np.percentile(image, 99.5))
    if not hi > 0:
        return None, "the image is black"
    # Otsu on a square-root scaling (the fall-off makes the range wide).
    g = np.sqrt(np.clip(image / hi, 0.0, 1.0))
    g8 = np.round(g * 255.0).astype(np.uint8)
    thr, binary = cv2.threshold(g8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7))
    binary = cv2.morphologyEx(binary, cv2.MORPH_OPEN, kernel)
    binary = cv2.morphologyEx(binary, cv2.MORPH_CLOSE, kernel)
    n, labels, stats, centroids = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n <= 1:
        return None, "no bright component"
    areas = stats[1:, cv2.CC_STAT_AREA].astype(float)
    ok = areas >= min_area * h * w
    if not np.any(ok):
        return None, f"no bright component covers {min_area:.0%} of the image"
    centre = np.array([w / 2.0, h / 2.0])
    d = np.linalg.norm((centroids[1:] - centre) / np.array([w, h]), axis=1)
    d[~ok] = np.inf
    lab = int(np.argmin(d)) + 1
    comp = labels == lab
    comp = _fill_holes(comp)
    rows = np.nonzero(comp.any(axis=1))[0]
    top, bottom = int(rows[0]), int(rows[-1])
    width = comp.sum(axis=1).astype(float)
    head_bottom = _neck_row(width, top, bottom)
    head = comp.copy()
    head[head_bottom + 1 :] = False
    cols = np.nonzero(head.any(axis=0))[0]
    left, right = int(cols[0]), int(cols[-1])
    bg = image[~comp]
    contrast = float(image[comp].mean() / max(float(bg.mean()) if bg.size else 0.0, 1e-12))
    return (left, top, right - left + 1, head_bottom - top + 1), contrast


def _inside(box, outer) -> bool:
    """Whether the centre of ``box`` lies inside ``outer`` (both (x, y, w, h))."""
    cx, cy = box[0] + box[2] / 2.0, box[1] + box[3] / 2.0
    return outer[0] <= cx <= outer[0] + outer[2] and outer[1] <= cy <= outer[1] + outer[3]


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill the holes of a binary component (eyes, dark hair inside the silhouette)."""
    h, w = mask.shape
    flood = np.zeros((h + 2, w + 2), dtype=np.uint8)
    flood[1:-1, 1:-1] = mask
    seeded = flood.copy()
    cv2.floodFill(seeded, np.zeros((h + 4, w + 4), np.uint8), (0, 0), 1)
    holes = seeded[1:-1, 1:-1] == 0
    return mask | holes


def _neck_row(width: np.ndarray, top: int, bottom: int) -> int:
    """Last row of the head in a head-and-shoulders width profile.

    Smooth the width per row; find the head's widest row in the upper part; below it the
    neck is the narrowest row before the width grows past the head's width (shoulders).
    Without shoulders (a head alone), the whole component is the head.
    """
    prof = np.convolve(width[top : bottom + 1], np.ones(9) / 9.0, mode="same")
    n = prof.size
    if n < 20:
        return bottom
    upper = prof[: max(int(0.7 * n), 1)]
    head_row = int(np.argmax(upper))
    head_w = float(upper[head_row])
    below = prof[head_row:]
    wider = np.nonzero(below > 1.15 * head_w)[0]
    if wider.size == 0:
        return bottom
    stop = head_row + int(wider[0])
    neck = head_row + int(np.argmin(prof[head_row : stop + 1]))
    if prof[neck] > 0.9 * head_w:
        # No narrowing: no neck to cut at; end the head where the shoulders start.
        neck = stop
    return top + neck


def crop_face(
    frames_ambient_free,
    *,
    detector: str = "auto",
    pad: float = 0.25,
    min_area: float = 0.02,
) -> Crop:
    """Find the face box in ambient-free frames.

    Parameters
    ----------
    frames_ambient_free : FrameSet, ndarray of shape (n_lights, H, W) or (H, W)
        Ambient-free frames (see :func:`subtract_ambient`), or one image (e.g. the mean
        frame, or an ambient frame for a detector check). Rows grow downward.
    detector : {"auto", "haar", "bright"}
        ``"haar"``: the Haar cascade only; ``"bright"``: the central bright component
        only; ``"auto"``: Haar, falling back to the bright component (recorded).
    pad : float
        Fraction of the detected box's width and height added on each side (clipped to
        the image).
    min_area : float
        Smallest bright component, as a fraction of the image.

    Returns
    -------
    Crop
        ``box`` (x, y, w, h), ``method`` that cropped, ``score``, and ``attempts``.

    Raises
    ------
    ValueError
        When no tried detector finds a face (the message says what each reported).
    """
    check_option("detector", detector, DETECTORS)
    if not (isinstance(pad, int | float) and 0.0 <= float(pad) <= 2.0):
        raise ValueError(f"pad must be a fraction in [0, 2]; got {pad!r}")
    if not 0.0 < float(min_area) < 1.0:
        raise ValueError(f"min_area must be a fraction in (0, 1); got {min_area!r}")
    image = _mean_image(frames_ambient_free)
    h, w = image.shape
    order = {"auto": ("haar", "bright"), "haar": ("haar",), "bright": ("bright",)}[detector]
    attempts: dict[str, str] = {}
    bright = _bright(image, float(min_area)) if detector == "auto" else None
    for name in order:
        if name == "haar":
            box, info = _haar(image)
            if box is not None and bright is not None and bright[0] is not None:
                # In the booth the face fills most of the bright head; a much smaller
                # Haar box is a face-like part (an eye and a brow), not the face.
                head = bright[0]
                if box[2] < 0.6 * head[2] or not _inside(box, head):
                    attempts[name] = f"Haar box {box} does not match the bright head {tuple(head)}"
                    continue
        else:
            box, info = bright if bright is not None else _bright(image, float(min_area))
        if box is None:
            attempts[name] = str(info)
            continue
        attempts[name] = "found"
        x, y, bw, bh = box
        px, py = pad * bw, pad * bh
        x0 = max(0, int(np.floor(x - px)))
        y0 = max(0, int(np.floor(y - py)))
        x1 = min(w, int(np.ceil(x + bw + px)))
        y1 = min(h, int(np.ceil(y + bh + py)))
        return Crop(
            box=(x0, y0, x1 - x0, y1 - y0),
            method=name,
            score=float(info),
            raw_box=(int(x), int(y), int(bw), int(bh)),
            image_size=(h, w),
            pad=float(pad),
            attempts=attempts,
        )
    detail = "; ".join(f"{k}: {v}" for k, v in attempts.items())
    raise ValueError(f"no face found in frames_ambient_free ({detail})")


def apply_crop(frameset, crop: Crop):
    """Cut the crop's box out of a frame set (or of any array of shape (..., H, W)).

    Parameters
    ----------
    frameset : FrameSet or ndarray of shape (..., H, W)
    crop : Crop

    Returns
    -------
    FrameSet or ndarray
        The same type. A FrameSet's ``meta["crop"]`` records the box in the original
        image (nested crops compose), the method, and ``principal_point_shift``
        ``(-x, -y)``: the principal point of the cropped frames is the original one plus
        this shift (pixel (column, row) ``p`` of the crop is ``p + (x, y)`` originally).
    """
    if not isinstance(crop, Crop):
        raise ValueError(f"crop must be a Crop; got {type(crop).__name__}")
    rs, cs = crop.slices
    if isinstance(frameset, FrameSet):
        if tuple(frameset.shape) != tuple(crop.image_size):
            raise ValueError(
                f"frameset must have the crop's image size {tuple(crop.image_size)}; "
                f"got {tuple(frameset.shape)}"
            )
        meta = dict(frameset.meta)
        x, y, bw, bh = crop.box
        prev = meta.get(CROP_META_KEY)
        ox, oy = prev["origin"] if isinstance(prev, dict) and "origin" in prev else (0, 0)
        record = crop.to_dict()
        record["origin"] = [int(ox + x), int(oy + y)]
        record["box_in_source"] = [int(ox + x), int(oy + y), int(bw), int(bh)]
        record["principal_point_shift"] = [-int(ox + x), -int(oy + y)]
        meta[CROP_META_KEY] = record
        return frameset.replace(
            frames=np.ascontiguousarray(frameset.frames[:, rs, cs]),
            dark=None if frameset.dark is None else np.ascontiguousarray(frameset.dark[rs, cs]),
            meta=meta,
        )
    arr = np.asarray(frameset)
    if arr.ndim < 2 or tuple(arr.shape[-2:]) != tuple(crop.image_size):
        raise ValueError(
            f"frameset must be a FrameSet or an array of shape (..., {crop.image_size[0]}, "
            f"{crop.image_size[1]}); got {arr.shape}"
        )
    return arr[..., rs, cs]
