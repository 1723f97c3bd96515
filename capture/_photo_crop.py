"""Face boxes of an ordinary photo under an unknown lamp (:func:`photo_crops`)."""

from __future__ import annotations

import cv2
import numpy as np

from _checks import check_array
from capture._crop import crop_face


def photo_crops(image, *, min_separation_px=12.0):
    """Face boxes of an ordinary photo, for starting the pose search (best guess first).

    A lamp from the side leaves half the face dark, where the Haar cascade often finds
    no face or a face-like part. The cascade (:func:`capture.crop_face`,
    ``detector="haar"``) is therefore run on the photo (method ``"haar"``), on the photo
    divided by its blur at 40 and 20 px (``"haar:ratio40"``, ``"haar:ratio20"``: local
    contrast, which removes most of the lamp's gradient) and on its logarithm
    (``"haar:log"``); on 40 synthetic walkers under random lamps within 60 degrees these
    found 35 faces, the plain photo 24. The bright component (``"bright"``) is tried only
    when the cascade finds nothing: under a lamp that also lights the background it need
    not be the head (so the ``"auto"`` check of the Haar box against it does not apply).
    Boxes whose centres lie within ``min_separation_px`` of an earlier one are dropped.

    Returns
    -------
    list of capture.Crop
        Non-empty; each ``method`` names the variant, ``attempts`` what every try reported.

    Raises
    ------
    ValueError
        When no variant finds a face.
    """
    img = check_array("image", image, ndim=2, finite=True).astype(np.float32)
    variants = (
        ("haar", img, "haar"),
        ("haar:ratio40", img / (cv2.GaussianBlur(img, (0, 0), 40.0) + 1e-3), "haar"),
        ("haar:ratio20", img / (cv2.GaussianBlur(img, (0, 0), 20.0) + 1e-3), "haar"),
        ("haar:log", np.log(np.maximum(img, 0.0) + 0.01), "haar"),
        ("bright", img, "bright"),
    )
    attempts, found = {}, []
    for name, variant, detector in variants:
        if detector == "bright" and found:
            attempts[name] = "not tried (the cascade found a face)"
            continue
        try:
            crop = crop_face(variant.astype(np.float32), detector=detector)
        except ValueError as exc:
            attempts[name] = str(exc)
            continue
        attempts[name] = "found"
        found.append((name, crop))
    if not found:
        detail = "; ".join(f"{k}: {v}" for k, v in attempts.items())
        raise ValueError(f"no face found in the image ({detail})")
    out, centres = [], []
    for name, crop in found:
        x, y, w, h = crop.raw_box
        c = np.array([x + w / 2, y + h / 2])
        if any(np.linalg.norm(c - o) < min_separation_px for o in centres):
            continue
        centres.append(c)
        out.append(
            type(crop)(
                crop.box, name, crop.score, crop.raw_box, crop.image_size, crop.pad, attempts
            )
        )
    return out
