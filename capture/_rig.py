"""The booth rig: camera intrinsics and pose, near point lights, nominal subject distance.

Axes are the camera's: x to the image's right, y up, z toward the viewer; the camera sits
at the origin and looks along -z, so a subject 2 m away is at z = -2. Light positions are
in metres; each light is a near point source whose irradiance falls off with the inverse
square of the distance.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from capture._untrusted import parse_json, read_bounded


@dataclass(frozen=True, eq=False)
class Rig:
    """A booth rig description.

    Parameters
    ----------
    name : str
        Rig name; frame sets and calibrations carry it.
    image_size : tuple of int
        (width, height) in pixels.
    focal_px : float
        Focal length in pixels.
    principal_point : tuple of float
        (cx, cy) in pixels (column, row).
    light_ids : tuple of str
        Identifier of each light, in flash order.
    light_positions : ndarray of shape (n_lights, 3)
        Light positions in metres, camera axes.
    light_intensities : ndarray of shape (n_lights,)
        Radiant intensity of each light (relative units; irradiance at 1 m).
    subject_distance_m : float
        Nominal distance of the subject from the camera.
    camera_rotation : ndarray of shape (3, 3)
        Rotation from camera axes to the booth's world axes (identity by default).
    camera_position_m : ndarray of shape (3,)
        Camera position in world axes.
    """

    name: str
    image_size: tuple
    focal_px: float
    principal_point: tuple
    light_ids: tuple
    light_positions: np.ndarray
    light_intensities: np.ndarray
    subject_distance_m: float = 2.0
    camera_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    camera_position_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"rig name must be a non-empty string; got {self.name!r}")
        try:
            size = tuple(int(v) for v in self.image_size)
        except (TypeError, ValueError, OverflowError):
            size = ()
        if len(size) != 2 or min(size) < 8:
            raise ValueError(
                f"image_size must be (width, height) of at least 8 pixels; got {self.image_size!r}"
            )
        object.__setattr__(self, "image_size", size)
        if not (0 < float(self.focal_px) < np.inf):
            raise ValueError(f"focal_px must be positive; got {self.focal_px!r}")
        object.__setattr__(self, "focal_px", float(self.focal_px))
        pp = tuple(float(v) for v in self.principal_point)
        if len(pp) != 2 or not np.all(np.isfinite(pp)):
            raise ValueError(f"principal_point must be (cx, cy); got {self.principal_point!r}")
        object.__setattr__(self, "principal_point", pp)
        pos = np.asarray(self.light_positions, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 3 or not np.all(np.isfinite(pos)):
            raise ValueError(
                f"light_positions must be a finite (n_lights >= 3, 3) array; got shape {pos.shape}"
            )
        n = pos.shape[0]
        object.__setattr__(self, "light_positions", pos)
        ids = tuple(str(i) for i in self.light_ids)
        if len(ids) != n or len(set(ids)) != n:
            raise ValueError(f"light_ids must be {n} unique names; got {list(ids)}")
        object.__setattr__(self, "light_ids", ids)
        inten = np.asarray(self.light_intensities, dtype=np.float64)
        if inten.shape != (n,) or not np.all((inten > 0) & np.isfinite(inten)):
            raise ValueError(
                f"light_intensities must be {n} positive numbers; got {inten.tolist()}"
            )
        object.__setattr__(self, "light_intensities", inten)
        if not (0 < float(self.subject_distance_m) < np.inf):
            raise ValueError(
                f"subject_distance_m must be positive; got {self.subject_distance_m!r}"
            )
        object.__setattr__(self, "subject_distance_m", float(self.subject_distance_m))
        rot = np.asarray(self.camera_rotation, dtype=np.float64)
        if (
            rot.shape != (3, 3)
            or not np.all(np.isfinite(rot))
            or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-6)
        ):
            raise ValueError("camera_rotation must be a 3x3 rotation matrix")
        object.__setattr__(self, "camera_rotation", rot)
        cpos = np.asarray(self.camera_position_m, dtype=np.float64)
        if cpos.shape != (3,) or not np.all(np.isfinite(cpos)):
            raise ValueError(f"camera_position_m must have 3 coordinates; got shape {cpos.shape}")
        object.__setattr__(self, "camera_position_m", cpos)

    @property
    def n_lights(self) -> int:
        return self.light_positions.shape[0]

    @property
    def intrinsics(self) -> np.ndarray:
        """The 3x3 camera matrix K (pixel columns right, rows down)."""
        cx, cy = self.principal_point
        return np.array([[self.focal_px, 0.0, cx], [0.0, self.focal_px, cy], [0.0, 0.0, 1.0]])

    def mm_per_pixel(self, distance_m: float | None = None) -> float:
        """Size of one pixel in mm on a fronto-parallel plane at ``distance_m``."""
        d = self.subject_distance_m if distance_m is None else float(distance_m)
        return 1000.0 * d / self.focal_px

    def light_directions_at(self, point_m) -> np.ndarray:
        """Unit vectors of shape (n_lights, 3) from ``point_m`` (3,) toward each light."""
        v = self.light_positions - np.asarray(point_m, dtype=np.float64)[None, :]
        return v / np.linalg.norm(v, axis=1, keepdims=True)

    def nominal_light_directions(self) -> np.ndarray:
        """Light directions seen from the nominal subject position on the optical axis."""
        return self.light_directions_at([0.0, 0.0, -self.subject_distance_m])

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "camera": {
                "image_size": list(self.image_size),
                "focal_px": self.focal_px,
                "principal_point": list(self.principal_point),
                "rotation": self.camera_rotation.tolist(),
                "position_m": self.camera_position_m.tolist(),
            },
            "lights": [
                {"id": lid, "position_m": pos.tolist(), "intensity": float(inten)}
                for lid, pos, inten in zip(
                    self.light_ids, self.light_positions, self.light_intensities, strict=True
                )
            ],
            "subject_distance_m": self.subject_distance_m,
        }

    @classmethod
    def from_dict(cls, doc: dict, *, where: str = "rig") -> Rig:
        try:
            cam = doc["camera"]
            lights = doc["lights"]
            if not isinstance(lights, list) or not lights:
                raise ValueError(f"{where}: 'lights' must be a non-empty list")
            return cls(
                name=doc["name"],
                image_size=tuple(cam["image_size"]),
                focal_px=cam["focal_px"],
                principal_point=tuple(cam["principal_point"]),
                camera_rotation=np.asarray(cam.get("rotation", np.eye(3).tolist())),
                camera_position_m=np.asarray(cam.get("position_m", [0.0, 0.0, 0.0])),
                light_ids=tuple(light["id"] for light in lights),
                light_positions=np.asarray(
                    [light["position_m"] for light in lights], dtype=np.float64
                ),
                light_intensities=np.asarray(
                    [light.get("intensity", 1.0) for light in lights], dtype=np.float64
                ),
                subject_distance_m=doc.get("subject_distance_m", 2.0),
            )
        except KeyError as exc:
            raise ValueError(f"{where}: missing key {exc.args[0]!r}") from None
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"{where}: {exc}") from None


DEFAULT_RIG_NAME = "photoface-default"

MAX_RIG_BYTES = 1024 * 1024
"""Largest rig file read: 1 MiB."""


def load_rig(path_or_name) -> Rig:
    """Read a rig from a JSON or TOML file, or return a built-in rig by name.

    The built-in rig is ``"photoface-default"``: a PHOTOFACE-like booth with four lights at
    the corners of an irregular rectangle around the camera and the subject at 2 m.
    """
    text = str(path_or_name)
    if text == DEFAULT_RIG_NAME:
        return default_rig()
    path = Path(text)
    if not path.is_file():
        raise FileNotFoundError(
            f"rig file not found: {path} (or use the built-in rig {DEFAULT_RIG_NAME!r})"
        )
    raw = read_bounded(path, MAX_RIG_BYTES, "rig file")
    if path.suffix.lower() == ".toml":
        try:
            doc = tomllib.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise ValueError(
                f"rig file {path} is not UTF-8 text (invalid byte at offset {exc.start})"
            ) from None
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"rig file {path} is not valid TOML: {exc}") from None
        except RecursionError:
            raise ValueError(f"rig file {path}: TOML nested too deeply") from None
    else:
        doc = parse_json(raw, f"rig file {path}")
    if not isinstance(doc, dict):
        raise ValueError(f"rig file {path} must hold an object")
    return Rig.from_dict(doc, where=str(path))


def save_rig(rig: Rig, path) -> Path:
    """Write ``rig`` as JSON."""
    path = Path(path)
    path.write_text(json.dumps(rig.to_dict(), indent=2))
    return path


def default_rig() -> Rig:
    """The built-in PHOTOFACE-like rig (see ``capture/data/photoface-default.json``)."""
    text = resources.files("capture").joinpath("data", "photoface-default.json").read_text()
    return Rig.from_dict(json.loads(text), where="built-in rig")
