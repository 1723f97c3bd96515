"""The synthetic booth: people with ground truth, walking through the rig's lights.

Everything is deterministic for a seed: person ``i`` of booth seed ``s`` is drawn from
``SeedSequence([s, i])``, session ``k`` of that person from ``SeedSequence([s, i, k, 1])``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from capture._frameset import FrameSet
from capture._rig import Rig, default_rig
from capture._synth_face import FaceModel, PcaFaceModel, build_face, sample_identity
from capture._synth_render import (
    F0_PAINT,
    F0_SKIN,
    brdf_radiance,
    ellipsoid_hit,
    head_surface,
    pixel_rays,
    rotation_matrix,
    sensor,
    shadow_map,
)

FRAME_INTERVAL_S = 0.010


def _sample_grid(grid, gx, gy):
    """Bilinear samples of a face-grid map at (column, row) points (1 outside)."""
    from capture._synth_render import _sample

    return _sample(grid.astype(np.float32), gx, gy, border=1.0)


WALL_DISTANCE_M = 5.0
WALL_ALBEDO = 0.25
# Labels of GroundTruth.regions.
REGION_BACKGROUND, REGION_SKIN, REGION_HAIR, REGION_OTHER_HEAD, REGION_NECK, REGION_CLOTHES = range(
    6
)
REGION_NAMES = ("background", "skin", "hair", "eyes_nostrils_rim", "neck", "clothes")


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """What a synthetic capture really shows, at the first lit frame's instant.

    Attributes
    ----------
    normals : ndarray of shape (H, W, 3)
        Unit normals in camera axes (x right, y up, z toward the camera); NaN where the
        pixel sees the background.
    height_mm : ndarray of shape (H, W)
        Height toward the camera in mm, relative to the plane at the rig's nominal
        subject distance; NaN on the background.
    depth_m : ndarray of shape (H, W)
        Distance along the optical axis in metres; NaN on the background.
    albedo : ndarray of shape (H, W)
    face_mask : ndarray of shape (H, W), bool
        Skin where photometric stereo applies (no hair, eyes, nostrils, clothes).
    object_mask : ndarray of shape (H, W), bool
        Head and shoulders (everything but the background wall).
    mm_per_pixel : float
        At the subject's distance.
    regions : ndarray of shape (H, W), int8, or None
        What each pixel sees: the index into ``REGION_NAMES`` (background, skin, hair,
        eyes/nostrils/head rim, neck, clothes).
    subject, session : int
    pose : dict
        yaw/pitch/roll (degrees), distance_m, centre_m, expression, motion per frame.
    """

    normals: np.ndarray
    height_mm: np.ndarray
    depth_m: np.ndarray
    albedo: np.ndarray
    face_mask: np.ndarray
    object_mask: np.ndarray
    mm_per_pixel: float
    regions: np.ndarray | None = None
    subject: int | None = None
    session: int | None = None
    pose: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)


class SyntheticBooth:
    """A booth that renders synthetic walkers and the reference sphere for a rig.

    Parameters
    ----------
    seed : int
        Booth seed; identities and sessions derive from it.
    rig : Rig, optional
        Default: the built-in PHOTOFACE-like rig.
    face_model : str or path, optional
        Folder (or file) of the Surrey Face Model; identities are then PCA coefficients
        drawn from the model's variances. Default: the built-in procedural model.
    bit_depth : int
        Sensor bit depth (default 12).
    full_well : float
        Electrons at full scale (shot noise).
    read_noise : float
        Read noise as a fraction of full scale.
    exposure : float
        Scale from radiance to sensor units.
    """

    def __init__(
        self,
        seed: int = 0,
        rig: Rig | None = None,
        *,
        face_model=None,
        bit_depth: int = 12,
        full_well: float = 15000.0,
        read_noise: float = 0.0015,
        exposure: float = 3.2,
    ):
        self.seed = int(seed)
        self.rig = rig if rig is not None else default_rig()
        self.pca = PcaFaceModel(face_model) if face_model is not None else None
        self.bit_depth = int(bit_depth)
        self.full_well = float(full_well)
        self.read_noise = float(read_noise)
        self.exposure = float(exposure)
        w, h = self.rig.image_size
        cx, cy = self.rig.principal_point
        self._rays = pixel_rays(w, h, self.rig.focal_px, cx, cy)
        self._identities: dict[int, FaceModel] = {}

    # -- people ---------------------------------------------------------------------------
    def identity(self, subject: int) -> FaceModel:
        """The identity of person ``subject`` (cached)."""
        subject = int(subject)
        if subject < 0:
            raise ValueError(f"subject must be a non-negative integer; got {subject}")
        if subject not in self._identities:
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, subject]))
            self._identities[subject] = sample_identity(rng, self.pca)
        return self._identities[subject]

    def session_parameters(self, subject: int, session: int, *, motion: bool = True) -> dict:
        """Pose, expression, distance, motion and ambient level of one pass."""
        rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, int(subject), int(session), 1])
        )
        distance = float(rng.uniform(1.8, 2.2))
        params = {
            "yaw": float(rng.uniform(-10, 10)),
            "pitch": float(rng.uniform(-10, 10)),
            "roll": float(rng.uniform(-5, 5)),
            "distance_m": distance,
            "offset_m": [float(rng.normal(0, 0.012)), float(0.012 + rng.normal(0, 0.012))],
            "expression": {
                "smile": float(rng.uniform(0, 0.6)),
                "mouth_open": float(rng.uniform(0, 0.3)),
                "brow_raise": float(rng.uniform(0, 0.6)),
            },
            "ambient": float(rng.uniform(0.02, 0.08)),
            "clothes_albedo": float(rng.uniform(0.15, 0.6)),
            "noise_seed": int(rng.integers(2**31)),
        }
        if motion:
            # Walking: up to ~2 px per frame across the image and ~1 % closer per frame.
            px = rng.uniform(-2.0, 2.0, size=2)
            per_px = distance / self.rig.focal_px
            params["velocity_m_per_frame"] = [
                float(px[0] * per_px),
                float(-px[1] * per_px),
                float(distance * rng.uniform(0.0, 0.01)),
            ]
        else:
            params["velocity_m_per_frame"] = [0.0, 0.0, 0.0]
        return params

    # -- rendering ------------------------------------------------------------------------
    def render_truth(
        self, subject: int, session: int = 0, *, params: dict | None = None
    ) -> GroundTruth:
        """Only the ground truth of a pass (no frames): geometry without shading.

        The same as ``render_walker(subject, session)[1]`` at a fraction of the cost, for
        training and testing code that needs true shapes only.
        """
        identity = self.identity(subject)
        p = params if params is not None else self.session_parameters(subject, session)
        face = build_face(identity, p["expression"])
        rot = rotation_matrix(p["yaw"], p["pitch"], p["roll"])
        centre0 = np.array([p["offset_m"][0], p["offset_m"][1], -p["distance_m"]])
        scene0 = self._scene(face, rot, centre0, p["clothes_albedo"])
        return self._truth(scene0, subject, session, p, centre0)

    def render_walker(
        self, subject: int, session: int = 0, *, motion: bool = True, params: dict | None = None
    ):
        """Render one pass of ``subject`` (lit frames L1..Ln, then the dark frame).

        Returns
        -------
        frameset : FrameSet
        truth : GroundTruth
            At the instant of the first lit frame.
        """
        identity = self.identity(subject)
        p = (
            params
            if params is not None
            else self.session_parameters(subject, session, motion=motion)
        )
        face = build_face(identity, p["expression"])
        rot = rotation_matrix(p["yaw"], p["pitch"], p["roll"])
        centre0 = np.array([p["offset_m"][0], p["offset_m"][1], -p["distance_m"]])
        vel = np.asarray(p["velocity_m_per_frame"], dtype=np.float64)
        rng = np.random.default_rng(p["noise_seed"])
        n = self.rig.n_lights
        shadows_local = [shadow_map(face, rot.T @ d) for d in self.rig.light_directions_at(centre0)]
        frames = []
        truth = None
        scene0 = self._scene(face, rot, centre0, p["clothes_albedo"])
        truth = self._truth(scene0, subject, session, p, centre0)
        for k in range(n + 1):  # n lit frames, then the dark frame
            scene = self._moved(scene0, k * vel, -centre0[2])
            ambient = self._ambient(scene, p["ambient"])
            if k < n:
                direct = self._direct(scene, k, shadows_local[k])
                signal = self.exposure * (direct + ambient)
            else:
                signal = self.exposure * ambient
            frames.append(
                sensor(
                    signal,
                    rng,
                    bit_depth=self.bit_depth,
                    full_well=self.full_well,
                    read_noise=self.read_noise,
                )
            )
        fs = self._frameset(
            np.stack(frames[:n]), frames[n], {"subject": int(subject), "session": int(session)}
        )
        return fs, truth

    def render_sphere(
        self,
        radius_m: float = 0.06,
        *,
        distance_m: float | None = None,
        albedo: float = 0.82,
        specular: float = 0.18,
        roughness: float = 0.33,
        ambient: float = 0.03,
    ):
        """Render the reference sphere (semi-glossy white paint) at the subject position.

        The paint is deliberately not skin's BRDF (as in the booth, the calibration object
        only roughly resembles skin); ``specular=0`` gives a matte Lambertian sphere.

        Returns
        -------
        frameset : FrameSet
        truth : GroundTruth
            With ``extra`` holding ``centre_px`` (column, row), ``radius_px`` and
            ``radius_m``.
        """
        d = self.rig.subject_distance_m if distance_m is None else float(distance_m)
        centre = np.array([0.0, 0.0, -d])
        rays = self._rays
        t = ellipsoid_hit(rays, centre, np.full(3, radius_m))
        hit = np.isfinite(t)
        point = rays * t[..., None]
        normal = (point - centre) / radius_m
        scene = self._background()
        scene["point"] = np.where(hit[..., None], point, scene["point"])
        scene["normal"] = np.where(hit[..., None], normal, scene["normal"])
        scene["albedo"] = np.where(hit, albedo, scene["albedo"])
        scene["specular"] = np.where(hit, specular, scene["specular"])
        scene["roughness"] = np.where(hit, roughness, scene["roughness"])
        scene["f0"] = np.where(hit, F0_PAINT, scene["f0"])
        scene["object"] = hit
        scene["skin"] = hit
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 2**20, 7]))
        n = self.rig.n_lights
        frames = []
        ambient = self._ambient(scene, ambient)
        for k in range(n):
            frames.append(
                sensor(
                    self.exposure * (self._direct(scene, k, None) + ambient),
                    rng,
                    bit_depth=self.bit_depth,
                    full_well=self.full_well,
                    read_noise=self.read_noise,
                )
            )
        dark = sensor(
            self.exposure * ambient,
            rng,
            bit_depth=self.bit_depth,
            full_well=self.full_well,
            read_noise=self.read_noise,
        )
        fs = self._frameset(
            np.stack(frames), dark, {"object": "reference_sphere", "radius_m": radius_m}
        )
        cx, cy = self.rig.principal_point
        f = self.rig.focal_px
        # The sphere's outline is a slightly elongated ellipse off-axis; on the axis it is a
        # circle of radius f * r / sqrt(d^2 - r^2).
        radius_px = f * radius_m / np.sqrt(d**2 - radius_m**2)
        normals = np.where(hit[..., None], normal, np.nan).astype(np.float32)
        truth = GroundTruth(
            normals=normals,
            height_mm=np.where(
                hit, (point[..., 2] + self.rig.subject_distance_m) * 1000.0, np.nan
            ).astype(np.float32),
            depth_m=np.where(hit, -point[..., 2], np.nan).astype(np.float32),
            albedo=np.where(hit, albedo, 0.0).astype(np.float32),
            face_mask=hit,
            object_mask=hit,
            regions=np.where(hit, REGION_SKIN, REGION_BACKGROUND).astype(np.int8),
            mm_per_pixel=self.rig.mm_per_pixel(d),
            pose={"distance_m": d},
            extra={"centre_px": (cx, cy), "radius_px": float(radius_px), "radius_m": radius_m},
        )
        return fs, truth

    # -- internals ------------------------------------------------------------------------
    def _frameset(self, frames, dark, meta) -> FrameSet:
        """The booth's frame set: lit frames every 10 ms in flash order, then the dark one."""
        n = frames.shape[0]
        return FrameSet(
            frames=frames,
            dark=dark,
            light_ids=self.rig.light_ids,
            rig=self.rig.name,
            light_positions=self.rig.light_positions,
            timestamps=np.arange(n) * FRAME_INTERVAL_S,
            dark_timestamp=n * FRAME_INTERVAL_S,
            exposure_s=0.004,
            bit_depth=self.bit_depth,
            meta={"synthetic": True, "booth_seed": self.seed, **meta},
        )

    def _background(self):
        rays = self._rays
        t = WALL_DISTANCE_M / -rays[..., 2]
        point = rays * t[..., None]
        h, w, _ = rays.shape
        normal = np.zeros((h, w, 3))
        normal[..., 2] = 1.0
        return {
            "point": point,
            "normal": normal,
            "albedo": np.full((h, w), WALL_ALBEDO),
            "specular": np.zeros((h, w)),
            "roughness": np.full((h, w), 0.5),
            "f0": np.full((h, w), F0_SKIN),
            "object": np.zeros((h, w), dtype=bool),
            "skin": np.zeros((h, w), dtype=bool),
            "regions": np.zeros((h, w), dtype=np.int8),
            "head": np.zeros((h, w), dtype=bool),
            "grid": None,
        }

    def _scene(self, face, rot, centre, clothes_albedo):
        scene = self._background()
        head = head_surface(self._rays, face, rot, centre)
        # Neck (skin, but not the face) and shoulders (clothes): ellipsoids below the head.
        t_head = np.where(head["hit"], head["t"], np.inf)
        best = t_head.copy()
        points = {}
        for name, offset, axes in (
            ("neck", (0.0, -0.115, -0.045), (0.056, 0.075, 0.055)),
            ("body", (0.0, -0.265, -0.07), (0.23, 0.12, 0.12)),
        ):
            c = centre + np.array(offset)
            ax = np.array(axes)
            t = ellipsoid_hit(self._rays, c, ax)
            t = np.where(np.isfinite(t), t, np.inf)
            front = t < best
            best = np.where(front, t, best)
            pt = self._rays * np.where(np.isfinite(t), t, 0.0)[..., None]
            nrm = (pt - c) / ax**2
            nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
            points[name] = (t, pt, nrm)
        is_head = head["hit"] & (t_head <= best)
        neck = np.isfinite(points["neck"][0]) & (points["neck"][0] <= best) & ~is_head
        body = np.isfinite(points["body"][0]) & (points["body"][0] <= best) & ~is_head & ~neck
        scene["point"] = np.where(is_head[..., None], head["point"], scene["point"])
        scene["normal"] = np.where(is_head[..., None], head["normal"], scene["normal"])
        for name, sel in (("neck", neck), ("body", body)):
            scene["point"] = np.where(sel[..., None], points[name][1], scene["point"])
            scene["normal"] = np.where(sel[..., None], points[name][2], scene["normal"])
        skin_tone = float(face.albedo[face.skin].mean()) if face.skin.any() else 0.5
        weave = 1.0 + 0.15 * np.sin(self._rays[..., 0] * 6000.0) * np.sin(
            self._rays[..., 1] * 5000.0
        )
        albedo = np.where(body, clothes_albedo * weave, scene["albedo"])
        albedo = np.where(neck, skin_tone * 0.95, albedo)
        scene["albedo"] = np.where(is_head, head["albedo"], albedo)
        scene["specular"] = np.where(is_head, head["specular"], np.where(neck, 0.04, 0.0))
        scene["roughness"] = np.where(is_head, head["roughness"], np.where(neck, 0.4, 0.5))
        scene["f0"] = np.full(is_head.shape, F0_SKIN)
        scene["object"] = is_head | body | neck
        scene["skin"] = head["skin"] & is_head
        regions = np.full(is_head.shape, REGION_BACKGROUND, dtype=np.int8)
        regions[body] = REGION_CLOTHES
        regions[neck] = REGION_NECK
        regions[is_head] = REGION_OTHER_HEAD
        regions[is_head & head["hair"]] = REGION_HAIR
        regions[scene["skin"]] = REGION_SKIN
        scene["regions"] = regions
        scene["head"] = is_head
        scene["grid"] = head["grid"]
        return scene

    def _moved(self, scene, shift_m, distance_m):
        """The scene after the person moved rigidly by ``shift_m`` (metres, camera axes).

        For the few millimetres a walker moves between frames the image motion is a
        similarity (translation plus the scale change of coming closer), so the frame-0
        geometry is warped instead of ray-cast again; the background wall stays put.
        """
        shift = np.asarray(shift_m, dtype=np.float64)
        if not np.any(shift):
            return scene
        f = self.rig.focal_px
        cx, cy = self.rig.principal_point
        d_new = distance_m - shift[2]
        scale = distance_m / d_new
        h, w = scene["albedo"].shape
        cols, rows = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        src_c = ((cols - cx - f * shift[0] / d_new) / scale + cx).astype(np.float32)
        src_r = ((rows - cy + f * shift[1] / d_new) / scale + cy).astype(np.float32)
        obj = (
            cv2.remap(
                scene["object"].astype(np.uint8), src_c, src_r, cv2.INTER_NEAREST, borderValue=0
            )
            > 0
        )
        out = dict(self._background())

        def warp(a, interp=cv2.INTER_LINEAR):
            a32 = np.ascontiguousarray(a, dtype=np.float32)
            return cv2.remap(a32, src_c, src_r, interp, borderMode=cv2.BORDER_REPLICATE).astype(
                np.float64
            )

        for key in ("albedo", "specular", "roughness", "f0"):
            out[key] = np.where(obj, warp(scene[key]), out[key])
        normal = np.stack([warp(scene["normal"][..., i]) for i in range(3)], axis=-1)
        normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
        out["normal"] = np.where(obj[..., None], normal, out["normal"])
        point = (
            np.stack([warp(scene["point"][..., i], cv2.INTER_NEAREST) for i in range(3)], axis=-1)
            + shift
        )
        out["point"] = np.where(obj[..., None], point, out["point"])
        out["regions"] = cv2.remap(
            scene["regions"].astype(np.uint8), src_c, src_r, cv2.INTER_NEAREST, borderValue=0
        ).astype(np.int8)
        for key in ("skin", "head"):
            out[key] = (
                cv2.remap(
                    scene[key].astype(np.uint8), src_c, src_r, cv2.INTER_NEAREST, borderValue=0
                )
                > 0
            )
        out["object"] = obj
        if scene["grid"] is not None:
            out["grid"] = np.stack(
                [warp(scene["grid"][..., i], cv2.INTER_NEAREST) for i in range(2)], axis=-1
            )
        return out

    def _direct(self, scene, k, shadow_local):
        """Radiance of light ``k`` in every pixel (before exposure).

        The wall behind the subject never moves: its radiance is computed once per light
        and booth; only the pixels of the subject (or sphere) are shaded per frame.
        """
        out = self._wall_direct(k).copy()
        idx = np.flatnonzero(scene["object"])
        if idx.size == 0:
            return out
        point = scene["point"].reshape(-1, 3)[idx]
        rad, irradiance = self._shade(
            k,
            point,
            scene["normal"].reshape(-1, 3)[idx],
            *(scene[key].reshape(-1)[idx] for key in ("albedo", "specular", "roughness", "f0")),
        )
        shade = np.ones(idx.size)
        if shadow_local is not None and scene["grid"] is not None:
            g = scene["grid"].reshape(-1, 2)[idx]
            s = _sample_grid(shadow_local, g[:, 0], g[:, 1])
            shade = np.where(scene["head"].reshape(-1)[idx], s, 1.0)
        out.reshape(-1)[idx] = irradiance * rad * shade
        return out

    def _shade(self, k, point, normal, albedo, specular, roughness, f0):
        pos = self.rig.light_positions[k]
        to_light = pos[None, :] - point
        r2 = np.sum(to_light**2, axis=-1)
        to_light /= np.sqrt(r2)[:, None]
        to_view = -point / np.linalg.norm(point, axis=-1, keepdims=True)
        rad = brdf_radiance(normal, to_light, to_view, albedo, specular, roughness, f0)
        return rad, self.rig.light_intensities[k] / r2

    def _wall_direct(self, k):
        cache = self.__dict__.setdefault("_wall_cache", {})
        if k not in cache:
            wall = self._background()
            rad, irradiance = self._shade(
                k,
                wall["point"].reshape(-1, 3),
                wall["normal"].reshape(-1, 3),
                *(wall[key].reshape(-1) for key in ("albedo", "specular", "roughness", "f0")),
            )
            cache[k] = (irradiance * rad).reshape(wall["albedo"].shape)
        return cache[k]

    def _ambient(self, scene, level):
        # Soft room light from above and in front: brighter on upward-facing surfaces.
        up = 0.6 + 0.4 * scene["normal"][..., 1]
        return level * scene["albedo"] * np.clip(up, 0.0, None)

    def _truth(self, scene, subject, session, p, centre):
        obj = scene["object"]
        point = scene["point"]
        normals = np.where(obj[..., None], scene["normal"], np.nan).astype(np.float32)
        return GroundTruth(
            normals=normals,
            height_mm=np.where(
                obj, (point[..., 2] + self.rig.subject_distance_m) * 1000.0, np.nan
            ).astype(np.float32),
            depth_m=np.where(obj, -point[..., 2], np.nan).astype(np.float32),
            albedo=np.where(obj, scene["albedo"], 0.0).astype(np.float32),
            face_mask=scene["skin"].copy(),
            regions=scene["regions"].copy(),
            object_mask=obj.copy(),
            mm_per_pixel=self.rig.mm_per_pixel(-centre[2]),
            subject=int(subject),
            session=int(session),
            pose={
                "yaw": p["yaw"],
                "pitch": p["pitch"],
                "roll": p["roll"],
                "distance_m": p["distance_m"],
                "centre_m": centre.tolist(),
                "expression": p["expression"],
                "velocity_m_per_frame": p["velocity_m_per_frame"],
                "ambient": p["ambient"],
            },
        )
