"""Ground truth of synthetic captures on disk: ``truth.npz`` and ``truth.json`` in the frame set folder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from capture._synth import GroundTruth

ARRAYS = ("normals", "height_mm", "depth_m", "albedo", "face_mask", "object_mask")


def save_ground_truth(truth: GroundTruth, folder) -> Path:
    """Write ``truth`` into ``folder`` (normally the frame set's own folder)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / "truth.part.npz"
    arrays = {k: getattr(truth, k) for k in ARRAYS}
    if truth.regions is not None:
        arrays["regions"] = truth.regions
    np.savez_compressed(tmp, **arrays)
    tmp.replace(folder / "truth.npz")
    doc = {
        "mm_per_pixel": truth.mm_per_pixel,
        "subject": truth.subject,
        "session": truth.session,
        "pose": truth.pose,
        "extra": truth.extra,
    }
    (folder / "truth.json").write_text(json.dumps(doc, indent=2))
    return folder


def load_ground_truth(folder) -> GroundTruth:
    """Read the ground truth written by :func:`save_ground_truth`."""
    folder = Path(folder)
    npz, js = folder / "truth.npz", folder / "truth.json"
    if not npz.is_file() or not js.is_file():
        raise FileNotFoundError(f"no ground truth (truth.npz and truth.json) in {folder}")
    with np.load(npz) as data:
        missing = [k for k in ARRAYS if k not in data]
        if missing:
            raise ValueError(f"{npz}: missing arrays {missing}")
        arrays = {k: data[k] for k in ARRAYS}
        arrays["regions"] = data["regions"] if "regions" in data else None
    try:
        doc = json.loads(js.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{js}: not valid JSON ({exc.msg})") from None
    extra = doc.get("extra", {})
    if "centre_px" in extra:
        extra["centre_px"] = tuple(extra["centre_px"])
    return GroundTruth(
        **arrays,
        mm_per_pixel=float(doc["mm_per_pixel"]),
        subject=doc.get("subject"),
        session=doc.get("session"),
        pose=doc.get("pose", {}),
        extra=extra,
    )
