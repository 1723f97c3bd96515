"""Ambient subtraction: the lit frames minus the dark (ambient-only) frame.

Every lit frame of the booth holds the light of its flash plus the room's ambient light;
the dark frame, taken with every booth light off, holds the ambient light alone. Their
difference is the image of the flash alone, which is what photometric stereo models.
Sensor noise makes the difference slightly negative where a flash adds nothing (the
background far from the lights, cast shadows); it is clipped at zero, since no light is
negative. Pixels that reached the sensor's full scale in a raw frame carry no shading
information and are reported in a saturation mask.
"""

from __future__ import annotations

import numpy as np

from capture._frameset import FrameSet

AMBIENT_META_KEY = "ambient"


def subtract_ambient(
    frameset: FrameSet,
    *,
    saturation_level: float = 0.98,
    allow_missing_dark: bool = False,
):
    """Subtract the dark frame from every lit frame, clip at zero, mark saturated pixels.

    Parameters
    ----------
    frameset : FrameSet
        Lit frames of shape (n_lights, H, W) and their dark frame of shape (H, W), linear
        intensities with the sensor's full scale at 1.0.
    saturation_level : float
        A pixel of a raw lit frame at or above this fraction of full scale (1.0) is
        saturated. In (0, 1].
    allow_missing_dark : bool
        Accept a frame set without a dark frame: the frames are then kept as they are
        (only clipped at zero) and the returned meta records that no ambient light was
        removed. By default a missing dark frame is an error, since the ambient light
        would otherwise silently bias every normal.

    Returns
    -------
    ambient_free : FrameSet
        ``frames - dark`` clipped at zero, of shape (n_lights, H, W), float32, with no dark
        frame. ``meta["ambient"]`` records what was done: ``subtracted`` (bool),
        ``dark_mean``, ``ambient_fraction`` (dark mean over lit mean), ``clipped_fraction`` (pixels raised to zero, per light id),
        ``saturation_level``, ``saturated_fraction`` (per light id) and
        ``saturated_any_fraction``.
    saturated : ndarray of shape (n_lights, H, W), bool
        Pixels at or above ``saturation_level`` in the raw lit frame (or in the dark
        frame, which saturates the pixel in every lit frame too).

    Raises
    ------
    ValueError
        When ``frameset`` is not a FrameSet, ``saturation_level`` is outside (0, 1], the
        frame set has no dark frame and ``allow_missing_dark`` is false, or the ambient
        light was already subtracted.
    """
    if not isinstance(frameset, FrameSet):
        raise ValueError(f"frameset must be a FrameSet; got {type(frameset).__name__}")
    level = float(saturation_level)
    if not 0.0 < level <= 1.0:
        raise ValueError(
            f"saturation_level must be a fraction of full scale in (0, 1]; got {saturation_level!r}"
        )
    previous = frameset.meta.get(AMBIENT_META_KEY)
    if isinstance(previous, dict) and previous.get("subtracted"):
        raise ValueError(
            "frameset: the ambient light was already subtracted (meta['ambient'] says so); "
            "subtracting it twice would remove the dark frame again"
        )
    frames = frameset.frames
    dark = frameset.dark
    if dark is None and not allow_missing_dark:
        raise ValueError(
            "frameset has no dark frame, so the ambient light cannot be removed; capture a "
            "dark frame (all booth lights off) with every frame set"
        )

    saturated = frames >= level
    if dark is not None:
        saturated |= (dark >= level)[None]
        diff = frames - dark[None]
    else:
        diff = frames.copy()
    negative = diff < 0
    np.maximum(diff, 0.0, out=diff)

    ids = frameset.light_ids
    record = {
        "subtracted": dark is not None,
        "dark_mean": None if dark is None else float(dark.mean()),
        # Share of the lit frames' light that was ambient (a booth-quality figure: a high
        # share means little flash light is left after the subtraction, i.e. more noise).
        "ambient_fraction": None
        if dark is None
        else float(dark.mean() / max(float(frames.mean()), 1e-12)),
        "dark_timestamp": frameset.dark_timestamp,
        "clipped_fraction": {lid: float(m.mean()) for lid, m in zip(ids, negative, strict=True)},
        "saturation_level": level,
        "saturated_fraction": {lid: float(s.mean()) for lid, s in zip(ids, saturated, strict=True)},
        "saturated_any_fraction": float(saturated.any(axis=0).mean()),
    }
    if dark is None:
        record["note"] = "no dark frame: the frames still hold the ambient light"
    meta = dict(frameset.meta)
    meta[AMBIENT_META_KEY] = record
    out = frameset.replace(frames=diff.astype(np.float32, copy=False), dark=None, meta=meta)
    return out, saturated


def is_ambient_free(frameset: FrameSet) -> bool:
    """True when ``frameset`` went through :func:`subtract_ambient` with a dark frame."""
    record = frameset.meta.get(AMBIENT_META_KEY)
    return isinstance(record, dict) and bool(record.get("subtracted"))
