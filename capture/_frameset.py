"""The frame set: the lit frames of one walker (or object), its dark frame and metadata."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

SUPPORTED_BIT_DEPTHS = (8, 10, 12, 14, 16)


def full_scale(bit_depth: int | None) -> float:
    """The largest code of ``bit_depth`` integer frames (1.0 for float frames)."""
    if bit_depth is None:
        return 1.0
    return float(2**bit_depth - 1)


@dataclass(frozen=True, eq=False)
class FrameSet:
    """The frames of one capture: one per light, plus an optional dark (ambient-only) frame.

    Values are linear intensities held as float32 and scaled so that the sensor's full
    scale is 1.0 (a 12-bit code ``k`` is ``k / 4095``); float inputs are kept as they are.

    Parameters
    ----------
    frames : ndarray of shape (n_lights, H, W)
        Lit frames, ``n_lights >= 3``, finite.
    dark : ndarray of shape (H, W) or None
        The frame taken with every booth light off (ambient light only).
    light_ids : tuple of str
        One identifier per lit frame (e.g. ``"L1"``), unique.
    rig : str
        Name of the rig that took the frames.
    light_positions : ndarray of shape (n_lights, 3) or None
        Light positions in metres in camera axes (x right, y up, z toward the camera;
        the camera at the origin looks along -z), where known.
    light_directions : ndarray of shape (n_lights, 3) or None
        Unit directions toward distant lights in camera axes, where known.
    timestamps : ndarray of shape (n_lights,) or None
        Time of each lit frame in seconds.
    dark_timestamp : float or None
        Time of the dark frame in seconds.
    exposure_s : float or None
        Exposure time in seconds.
    bit_depth : int or None
        Bit depth of the integer source data (8, 10, 12, 14 or 16); None for float data.
        Frames are stored at this depth on disk.
    meta : dict
        Free JSON-serialisable metadata (subject, session, anything).
    """

    frames: np.ndarray
    light_ids: tuple
    rig: str = "unknown"
    dark: np.ndarray | None = None
    light_positions: np.ndarray | None = None
    light_directions: np.ndarray | None = None
    timestamps: np.ndarray | None = None
    dark_timestamp: float | None = None
    exposure_s: float | None = None
    bit_depth: int | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        frames = np.asarray(self.frames)
        if frames.ndim != 3:
            raise ValueError(f"frames must have shape (n_lights, H, W); got shape {frames.shape}")
        if frames.shape[0] < 3:
            raise ValueError(
                f"frames must hold at least 3 lit frames for photometric stereo; got {frames.shape[0]}"
            )
        if frames.dtype.kind not in "fiu":
            raise ValueError(f"frames must be numeric; got dtype {frames.dtype}")
        frames = frames.astype(np.float32, copy=False)
        if not np.all(np.isfinite(frames)):
            bad = np.argwhere(~np.all(np.isfinite(frames), axis=(1, 2))).ravel().tolist()
            raise ValueError(f"frames must be finite; frames {bad} hold NaN or infinite values")
        object.__setattr__(self, "frames", frames)
        n, h, w = frames.shape

        ids = tuple(str(i) for i in self.light_ids)
        if len(ids) != n:
            raise ValueError(f"light_ids must name each of the {n} frames; got {len(ids)} ids")
        if len(set(ids)) != n:
            raise ValueError(f"light_ids must be unique; got {list(ids)}")
        object.__setattr__(self, "light_ids", ids)

        if self.bit_depth is not None and self.bit_depth not in SUPPORTED_BIT_DEPTHS:
            raise ValueError(
                f"bit_depth must be one of {SUPPORTED_BIT_DEPTHS} or None; got {self.bit_depth!r}"
            )

        if self.dark is not None:
            dark = np.asarray(self.dark)
            if dark.shape != (h, w):
                raise ValueError(f"dark must have the frames' size {(h, w)}; got {dark.shape}")
            dark = dark.astype(np.float32, copy=False)
            if not np.all(np.isfinite(dark)):
                raise ValueError("dark must be finite")
            # The dark frame holds the ambient light only; brighter than the lit frames means
            # the frames were swapped or a light failed.
            if float(dark.mean()) > float(frames.mean()):
                raise ValueError(
                    f"dark frame is brighter than the lit frames (mean {dark.mean():.4g} > "
                    f"{frames.mean():.4g}): frames swapped, or the lights did not fire"
                )
            object.__setattr__(self, "dark", dark)

        for name in ("light_positions", "light_directions"):
            value = getattr(self, name)
            if value is not None:
                arr = np.asarray(value, dtype=np.float64)
                if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
                    raise ValueError(
                        f"{name} must be a finite array of shape ({n}, 3); got shape {arr.shape}"
                    )
                if name == "light_directions":
                    norms = np.linalg.norm(arr, axis=1)
                    if np.any(norms < 1e-9):
                        raise ValueError("light_directions must be non-zero vectors")
                    arr = arr / norms[:, None]
                object.__setattr__(self, name, arr)
        if self.timestamps is not None:
            ts = np.asarray(self.timestamps, dtype=np.float64)
            if ts.shape != (n,) or not np.all(np.isfinite(ts)):
                raise ValueError(f"timestamps must be {n} finite numbers; got shape {ts.shape}")
            object.__setattr__(self, "timestamps", ts)
        if self.exposure_s is not None and not (self.exposure_s > 0):
            raise ValueError(f"exposure_s must be positive; got {self.exposure_s!r}")
        if not isinstance(self.meta, dict):
            raise ValueError(f"meta must be a dict; got {type(self.meta).__name__}")

    @property
    def n_lights(self) -> int:
        return self.frames.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        """Image size (H, W)."""
        return self.frames.shape[1:]

    def replace(self, **changes) -> FrameSet:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def quality(self, *, saturation_level: float = 0.98, dark_level: float = 0.02) -> dict:
        """Quality figures (not errors): saturated and too-dark pixel fractions.

        A pixel is saturated in a frame at or above ``saturation_level`` of full scale;
        it is too dark when its ambient-free value (frame minus dark) is below
        ``dark_level`` of full scale in every frame.

        Returns
        -------
        dict
            ``saturated_fraction`` (per light id), ``saturated_any_fraction``,
            ``too_dark_fraction``.
        """
        top = saturation_level * (
            1.0 if self.bit_depth is not None else float(self.frames.max() or 1.0)
        )
        saturated = self.frames >= top
        lit = self.frames - (self.dark if self.dark is not None else 0.0)
        too_dark = np.all(lit < dark_level, axis=0)
        return {
            "saturated_fraction": {
                lid: float(s.mean()) for lid, s in zip(self.light_ids, saturated, strict=True)
            },
            "saturated_any_fraction": float(saturated.any(axis=0).mean()),
            "too_dark_fraction": float(too_dark.mean()),
        }
