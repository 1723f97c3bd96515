"""The synthetic booth: people with ground truth, walking through the rig's lights.

Everything is deterministic for a seed: person ``i`` of booth seed ``s`` is drawn from
``SeedSequence([s, i])``, session ``k`` of that person from ``SeedSequence([s, i, k, 1])``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from capture._frameset import FrameSet
from capture._rig import Rig, default_rig
from capture._synth_face import FaceModel, PcaFaceModel, build_face, sample_identity
from capture._synth_render import (
    F0_PAINT,
    F0_SKIN,
    _sample,
    cast_head,
    ellipsoid_hit,
    head_surface,
    pixel_rays,
    rotation_matrix,
    sensor,
    shadow_map,
)

FRAME_INTERVAL_S = 0.010

VARIATIONS = ("expression", "pose")
# With variation "pose": head yaw and pitch up to these (degrees); the default passes turn
# up to 10 degrees either way.
POSE_YAW_DEG = 20.0
POSE_PITCH_DEG = 10.0


def check_variation(variation) -> frozenset:
    """``variation`` as a set of names from ``VARIATIONS``; ValueError on anything else.

    Accepts an iterable of names or one comma-separated string (``"expression,pose"``).
    """
    if isinstance(variation, str):
        variation = [v.strip() for v in variation.split(",") if v.strip()]
    try:
        names = frozenset(variation)
    except TypeError:
        raise ValueError(
            f"variation must be names from {list(VARIATIONS)}; got {variation!r}"
        ) from None
    unknown = sorted(str(v) for v in names - set(VARIATIONS))
    if unknown:
        raise ValueError(
            f"variation must be names from {list(VARIATIONS)}; got {', '.join(unknown)}"
        )
    return names


def _sample_grid(grid, gx, gy):
    """Bilinear samples of a face-grid map at (column, row) points (1 outside)."""
    return _sample(grid.astype(np.float32), gx, gy, border=1.0)


def _room_light(level, albedo, normal_y):
    # Soft room light from above and in front: brighter on upward-facing surfaces.
    return level * albedo * np.clip(0.6 + 0.4 * normal_y, 0.0, None)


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


@dataclass(eq=False)
class _Scene:
    """What the camera sees, kept compact: the object's pixels; every other pixel sees the wall.

    Attributes
    ----------
    shape : tuple (H, W)
    index : ndarray of shape (N,), intp
        Flat (row-major) indices of the object's pixels, increasing.
    point, normal : ndarray of shape (N, 3)
        Surface points (metres) and unit normals in camera axes.
    albedo, specular, roughness, f0 : ndarray of shape (N,)
        Material.
    head, skin : ndarray of shape (N,), bool
    regions : ndarray of shape (N,), int8
        Indices into ``REGION_NAMES``.
    grid : ndarray of shape (N, 2), or None
        Face-grid (column, row) coordinates of head pixels (-10 on other pixels); None
        when there is no head (the sphere).
    wall : dict
        The booth's full-frame wall maps (read-only), keyed like the full-frame maps.
    """

    shape: tuple
    index: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    roughness: np.ndarray
    f0: np.ndarray
    head: np.ndarray
    skin: np.ndarray
    regions: np.ndarray
    grid: np.ndarray | None
    wall: dict

    def __getitem__(self, key):
        """Full-frame map of ``key`` (H, W[, k]) with the wall's values off the object.

        Keys: the wall's (``point``, ``normal``, ``albedo``, ``specular``, ``roughness``,
        ``f0``), ``object``, ``head``, ``skin``, ``regions`` and ``grid`` (None without a
        head). This is the form in which :mod:`capture._synth_photo` shades a scene.
        """
        h, w = self.shape
        if key == "object":
            out = np.zeros(h * w, dtype=bool)
            out[self.index] = True
            return out.reshape(h, w)
        if key in ("head", "skin", "regions"):
            values = getattr(self, key)
            out = np.zeros(h * w, dtype=values.dtype)
            out[self.index] = values
            return out.reshape(h, w)
        if key == "grid":
            if self.grid is None:
                return None
            out = np.full((h * w, 2), -10.0)
            out[self.index] = self.grid
            return out.reshape(h, w, 2)
        if key in self.wall:
            out = np.array(self.wall[key])
            out.reshape((h * w,) + out.shape[2:])[self.index] = getattr(self, key)
            return out
        raise KeyError(key)

    @cached_property
    def slots(self) -> np.ndarray:
        """(H, W) int32: each object pixel's position in the compact arrays, -1 elsewhere."""
        out = np.full(self.shape, -1, dtype=np.int32)
        out.reshape(-1)[self.index] = np.arange(self.index.size, dtype=np.int32)
        return out

    @cached_property
    def warp_material(self) -> tuple[np.ndarray, np.ndarray]:
        """What a motion warp interpolates, float32 as the warp reads it.

        Returns (N, 7) for the object's pixels and (7,) for the wall (uniform in both):
        albedo, specular, roughness, f0 and the normal's three components.
        """
        keys = ("albedo", "specular", "roughness", "f0")
        obj = np.column_stack([getattr(self, k) for k in keys] + [self.normal])
        wall = [self.wall[k].flat[0] for k in keys] + list(self.wall["normal"][0, 0])
        return obj.astype(np.float32), np.array(wall, dtype=np.float32)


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
    variation : iterable of {"expression", "pose"} or str
        Wider variation between a person's passes: ``"pose"`` turns the head up to
        ``POSE_YAW_DEG`` / ``POSE_PITCH_DEG``; ``"expression"`` gives stronger procedural
        expressions and, with a face model, its expression blendshapes. Default: none.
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
        variation=(),
        bit_depth: int = 12,
        full_well: float = 15000.0,
        read_noise: float = 0.0015,
        exposure: float = 3.2,
    ):
        self.seed = int(seed)
        self.rig = rig if rig is not None else default_rig()
        self.pca = PcaFaceModel(face_model) if face_model is not None else None
        self.variation = check_variation(variation)
        if "expression" in self.variation and self.pca is not None and self.pca.expressions is None:
            raise ValueError(
                f"variation 'expression' with face_model {face_model} needs its expression "
                "blendshapes (expression_deformations)"
            )
        self.bit_depth = int(bit_depth)
        self.full_well = float(full_well)
        self.read_noise = float(read_noise)
        self.exposure = float(exposure)
        w, h = self.rig.image_size
        cx, cy = self.rig.principal_point
        self._rays = pixel_rays(w, h, self.rig.focal_px, cx, cy)
        self._identities: dict[int, FaceModel] = {}
        # Built on first use and kept: the wall's maps and its radiance per light.
        self._wall: dict | None = None
        self._wall_cache: dict[int, np.ndarray] = {}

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
        if self.variation:
            self._vary(params, subject, session)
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

    def _vary(self, params: dict, subject: int, session: int) -> None:
        """Widen a pass's pose and expression (``variation``), from a stream of its own.

        The default passes are drawn first and unchanged, so a booth without variation
        renders what it always did.
        """
        rng = np.random.default_rng(
            np.random.SeedSequence([self.seed, int(subject), int(session), 2])
        )
        if "pose" in self.variation:
            params["yaw"] = float(rng.uniform(-POSE_YAW_DEG, POSE_YAW_DEG))
            params["pitch"] = float(rng.uniform(-POSE_PITCH_DEG, POSE_PITCH_DEG))
        if "expression" in self.variation:
            expression = {
                "smile": float(rng.uniform(0, 1.0)),
                "mouth_open": float(rng.uniform(0, 0.6)),
                "brow_raise": float(rng.uniform(0, 1.0)),
            }
            if self.pca is not None:
                # one dominant expression of the Surrey blendshapes, traces of the others
                n = self.pca.expressions.shape[0]
                weights = rng.uniform(0, 0.15, size=n)
                weights[rng.integers(n)] = rng.uniform(0, 0.7)
                expression["blendshapes"] = [float(w) for w in weights]
            params["expression"] = expression

    def _face(self, subject: int, p: dict):
        identity = self.identity(subject)
        weights = p["expression"].get("blendshapes")
        if weights is not None:
            if self.pca is None:
                raise ValueError("expression blendshapes need a face_model")
            identity = self.pca.with_expression(identity, weights)
        return build_face(identity, p["expression"])

    # -- rendering ------------------------------------------------------------------------
    def render_truth(
        self, subject: int, session: int = 0, *, params: dict | None = None
    ) -> GroundTruth:
        """Only the ground truth of a pass (no frames): geometry without shading.

        The same as ``render_walker(subject, session)[1]`` at a fraction of the cost, for
        training and testing code that needs true shapes only.
        """
        p = params if params is not None else self.session_parameters(subject, session)
        face = self._face(subject, p)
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
        p = (
            params
            if params is not None
            else self.session_parameters(subject, session, motion=motion)
        )
        face = self._face(subject, p)
        rot = rotation_matrix(p["yaw"], p["pitch"], p["roll"])
        centre0 = np.array([p["offset_m"][0], p["offset_m"][1], -p["distance_m"]])
        vel = np.asarray(p["velocity_m_per_frame"], dtype=np.float64)
        rng = np.random.default_rng(p["noise_seed"])
        n = self.rig.n_lights
        shadows_local = [shadow_map(face, rot.T @ d) for d in self.rig.light_directions_at(centre0)]
        scene0 = self._scene(face, rot, centre0, p["clothes_albedo"])
        truth = self._truth(scene0, subject, session, p, centre0)
        frames = []
        for k in range(n + 1):  # n lit frames, then the dark frame
            scene = self._moved(scene0, k * vel, -centre0[2])
            if k < n:
                signal = self._signal(scene, p["ambient"], k, shadows_local[k])
            else:
                signal = self._signal(scene, p["ambient"])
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
        t = self._ellipsoid_hit(centre, np.full(3, radius_m))
        index = np.flatnonzero(np.isfinite(t))
        point = self._rays.reshape(-1, 3)[index] * t[index][:, None]
        m = index.size
        scene = _Scene(
            shape=self._rays.shape[:2],
            index=index,
            point=point,
            normal=(point - centre) / radius_m,
            albedo=np.full(m, albedo, dtype=np.float64),
            specular=np.full(m, specular, dtype=np.float64),
            roughness=np.full(m, roughness, dtype=np.float64),
            f0=np.full(m, F0_PAINT),
            head=np.zeros(m, dtype=bool),
            skin=np.ones(m, dtype=bool),
            regions=np.full(m, REGION_SKIN, dtype=np.int8),
            grid=None,
            wall=self._background(),
        )
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 2**20, 7]))
        n = self.rig.n_lights
        frames = []
        for k in range(n):
            frames.append(
                sensor(
                    self._signal(scene, ambient, k, None),
                    rng,
                    bit_depth=self.bit_depth,
                    full_well=self.full_well,
                    read_noise=self.read_noise,
                )
            )
        dark = sensor(
            self._signal(scene, ambient),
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
        normals, height_mm, depth_m, albedo_map = self._truth_maps(scene)
        hit = scene["object"]
        truth = GroundTruth(
            normals=normals,
            height_mm=height_mm,
            depth_m=depth_m,
            albedo=albedo_map,
            face_mask=hit,
            object_mask=hit,
            regions=scene["regions"],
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

    def _background(self) -> dict:
        """Full-frame maps (H, W[, 3]) of the wall behind the subject (built once, read-only)."""
        if self._wall is None:
            rays = self._rays
            t = WALL_DISTANCE_M / -rays[..., 2]
            point = rays * t[..., None]
            h, w, _ = rays.shape
            normal = np.zeros((h, w, 3))
            normal[..., 2] = 1.0
            wall = {
                "point": point,
                "normal": normal,
                "albedo": np.full((h, w), WALL_ALBEDO),
                "specular": np.zeros((h, w)),
                "roughness": np.full((h, w), 0.5),
                "f0": np.full((h, w), F0_SKIN),
            }
            for a in wall.values():
                a.flags.writeable = False
            self._wall = wall
        return self._wall

    def _window(self, centre, axes):
        """Pixel rows and columns (r0, r1, c0, c1) that can see an axis-aligned ellipsoid.

        The image of the ellipsoid lies in that of its bounding box, whose corners'
        images bound it (perspective maps convex sets to convex sets); 2 pixels of margin.
        None when no pixel can see it.
        """
        w, h = self.rig.image_size
        corners = centre + np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * axes
        if np.any(corners[:, 2] >= 0):  # reaches behind the camera: every pixel may see it
            return 0, h, 0, w
        f = self.rig.focal_px
        cx, cy = self.rig.principal_point
        cols = cx + f * corners[:, 0] / -corners[:, 2]
        rows = cy - f * corners[:, 1] / -corners[:, 2]
        c0 = max(int(np.floor(cols.min())) - 2, 0)
        c1 = min(int(np.ceil(cols.max())) + 3, w)
        r0 = max(int(np.floor(rows.min())) - 2, 0)
        r1 = min(int(np.ceil(rows.max())) + 3, h)
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    def _ellipsoid_hit(self, centre, axes) -> np.ndarray:
        """Ray parameters (H * W,) of an ellipsoid's first hits (NaN where missed)."""
        h, w, _ = self._rays.shape
        t = np.full((h, w), np.nan)
        win = self._window(centre, axes)
        if win is not None:
            r0, r1, c0, c1 = win
            t[r0:r1, c0:c1] = ellipsoid_hit(self._rays[r0:r1, c0:c1], centre, axes)
        return t.reshape(-1)

    def _scene(self, face, rot, centre, clothes_albedo) -> _Scene:
        """Head (ray-cast face), neck and shoulders, whichever is nearest in each pixel."""
        rays = self._rays.reshape(-1, 3)
        t_cast = cast_head(self._rays, face, rot, centre).reshape(-1)
        hit = np.isfinite(t_cast)
        t_head = np.where(hit, t_cast, np.inf)
        best = t_head.copy()
        # Neck (skin, but not the face) and shoulders (clothes): ellipsoids below the head.
        parts = {}
        for name, offset, axes in (
            ("neck", (0.0, -0.115, -0.045), (0.056, 0.075, 0.055)),
            ("body", (0.0, -0.265, -0.07), (0.23, 0.12, 0.12)),
        ):
            c = centre + np.array(offset)
            ax = np.array(axes)
            t = self._ellipsoid_hit(c, ax)
            t = np.where(np.isfinite(t), t, np.inf)
            best = np.where(t < best, t, best)
            parts[name] = (t, c, ax)
        is_head = hit & (t_head <= best)
        t_neck, t_body = parts["neck"][0], parts["body"][0]
        neck = np.isfinite(t_neck) & (t_neck <= best) & ~is_head
        body = np.isfinite(t_body) & (t_body <= best) & ~is_head & ~neck
        index = np.flatnonzero(is_head | neck | body)
        m = index.size
        sel = {"head": is_head[index], "neck": neck[index], "body": body[index]}

        point = np.empty((m, 3))
        normal = np.empty((m, 3))
        albedo = np.empty(m)
        specular = np.empty(m)
        roughness = np.empty(m)
        skin = np.zeros(m, dtype=bool)
        hair = np.zeros(m, dtype=bool)
        grid = np.full((m, 2), -10.0)
        on_head = sel["head"]
        hidx = index[on_head]
        hs = head_surface(rays[hidx], t_cast[hidx], face, rot, centre)
        point[on_head] = hs["point"]
        normal[on_head] = hs["normal"]
        albedo[on_head] = hs["albedo"]
        specular[on_head] = hs["specular"]
        roughness[on_head] = hs["roughness"]
        skin[on_head] = hs["skin"]
        hair[on_head] = hs["hair"]
        grid[on_head] = hs["grid"]
        for name in ("neck", "body"):
            t, c, ax = parts[name]
            pidx = index[sel[name]]
            pt = rays[pidx] * t[pidx][:, None]
            nrm = (pt - c) / ax**2
            nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
            point[sel[name]] = pt
            normal[sel[name]] = nrm
        skin_tone = float(face.albedo[face.skin].mean()) if face.skin.any() else 0.5
        bidx = index[sel["body"]]
        weave = 1.0 + 0.15 * np.sin(rays[bidx, 0] * 6000.0) * np.sin(rays[bidx, 1] * 5000.0)
        albedo[sel["body"]] = clothes_albedo * weave
        albedo[sel["neck"]] = skin_tone * 0.95
        specular[sel["neck"]] = 0.04
        specular[sel["body"]] = 0.0
        roughness[sel["neck"]] = 0.4
        roughness[sel["body"]] = 0.5
        regions = np.full(m, REGION_BACKGROUND, dtype=np.int8)
        regions[sel["body"]] = REGION_CLOTHES
        regions[sel["neck"]] = REGION_NECK
        regions[on_head] = REGION_OTHER_HEAD
        regions[hair] = REGION_HAIR
        regions[skin] = REGION_SKIN
        return _Scene(
            shape=self._rays.shape[:2],
            index=index,
            point=point,
            normal=normal,
            albedo=albedo,
            specular=specular,
            roughness=roughness,
            f0=np.full(m, F0_SKIN),
            head=on_head,
            skin=skin,
            regions=regions,
            grid=grid,
            wall=self._background(),
        )

    def _moved(self, scene: _Scene, shift_m, distance_m) -> _Scene:
        """The scene after the person moved rigidly by ``shift_m`` (metres, camera axes).

        For the few millimetres a walker moves between frames the image motion is a
        similarity (translation plus the scale change of coming closer), so the frame-0
        geometry is warped instead of ray-cast again; the background wall stays put.
        Material and normals are interpolated bilinearly (normals renormalised), the
        rest is taken from the nearest source pixel.
        """
        shift = np.asarray(shift_m, dtype=np.float64)
        if not np.any(shift):
            return scene
        f = self.rig.focal_px
        cx, cy = self.rig.principal_point
        d_new = distance_m - shift[2]
        scale = distance_m / d_new
        h, w = scene.shape
        # The source pixel of destination (column c, row r) is (xs[c], ys[r]), float32 as
        # cv2.remap's maps.
        xs = ((np.arange(w, dtype=np.float32) - cx - f * shift[0] / d_new) / scale + cx).astype(
            np.float32
        )
        ys = ((np.arange(h, dtype=np.float32) - cy + f * shift[1] / d_new) / scale + cy).astype(
            np.float32
        )
        from capture._synth_kernels import warp_scene

        material, wall = scene.warp_material
        grid = scene.grid if scene.grid is not None else np.zeros((scene.index.size, 2))
        index, src, values, normal, point, grid_new = warp_scene(
            scene.slots, material, wall, xs, ys, scene.point, shift, grid
        )
        return _Scene(
            shape=scene.shape,
            index=index,
            point=point,
            normal=normal,
            albedo=values[:, 0],
            specular=values[:, 1],
            roughness=values[:, 2],
            f0=values[:, 3],
            head=scene.head[src],
            skin=scene.skin[src],
            regions=scene.regions[src],
            grid=grid_new if scene.grid is not None else None,
            wall=scene.wall,
        )

    def _signal(self, scene: _Scene, level: float, k: int | None = None, shadow_local=None):
        """Sensor signal (H, W) before noise: light ``k`` (None: no flash) plus room light."""
        ambient_wall = _room_light(level, WALL_ALBEDO, 0.0)
        ambient = _room_light(level, scene.albedo, scene.normal[:, 1])
        if k is None:
            out = np.full(scene.shape, self.exposure * ambient_wall)
            on_object = self.exposure * ambient
        else:
            out = self.exposure * (self._wall_direct(k) + ambient_wall)
            on_object = self.exposure * (self._direct(scene, k, shadow_local) + ambient)
        out.reshape(-1)[scene.index] = on_object
        return out

    def _direct(self, scene: _Scene, k, shadow_local):
        """Radiance of light ``k`` (N,) on the object's pixels (before exposure).

        The wall behind the subject never moves: its radiance is computed once per light
        and booth (:meth:`_wall_direct`); only the subject's (or sphere's) pixels are
        shaded per frame.
        """
        radiance = self._shade(
            k, scene.point, scene.normal, scene.albedo, scene.specular, scene.roughness, scene.f0
        )
        shade = np.ones(scene.index.size)
        if shadow_local is not None and scene.grid is not None:
            s = _sample_grid(shadow_local, scene.grid[:, 0], scene.grid[:, 1])
            shade = np.where(scene.head, s, 1.0)
        return radiance * shade

    def _shade(self, k, point, normal, albedo, specular, roughness, f0):
        """Radiance (N,) of light ``k`` at points (N, 3) with normals (N, 3) and material."""
        from capture._synth_kernels import shade

        return shade(
            point,
            normal,
            albedo,
            specular,
            roughness,
            f0,
            self.rig.light_positions[k],
            float(self.rig.light_intensities[k]),
        )

    def _wall_direct(self, k):
        if k not in self._wall_cache:
            wall = self._background()
            radiance = self._shade(
                k,
                wall["point"].reshape(-1, 3),
                wall["normal"].reshape(-1, 3),
                *(wall[key].reshape(-1) for key in ("albedo", "specular", "roughness", "f0")),
            ).reshape(wall["albedo"].shape)
            radiance.flags.writeable = False
            self._wall_cache[k] = radiance
        return self._wall_cache[k]

    def _ambient(self, scene, level):
        """Room light (H, W) in every pixel of ``scene`` (full frame)."""
        return _room_light(level, scene["albedo"], scene["normal"][..., 1])

    def _truth_maps(self, scene: _Scene):
        """Full-frame float32 normals, height (mm), depth (m) and albedo of the object."""
        h, w = scene.shape
        idx = scene.index
        z = scene.point[:, 2]
        normals = np.full((h * w, 3), np.nan, dtype=np.float32)
        normals[idx] = scene.normal
        height = np.full(h * w, np.nan, dtype=np.float32)
        height[idx] = (z + self.rig.subject_distance_m) * 1000.0
        depth = np.full(h * w, np.nan, dtype=np.float32)
        depth[idx] = -z
        albedo = np.zeros(h * w, dtype=np.float32)
        albedo[idx] = scene.albedo
        return (
            normals.reshape(h, w, 3),
            height.reshape(h, w),
            depth.reshape(h, w),
            albedo.reshape(h, w),
        )

    def _truth(self, scene: _Scene, subject, session, p, centre):
        normals, height_mm, depth_m, albedo = self._truth_maps(scene)
        return GroundTruth(
            normals=normals,
            height_mm=height_mm,
            depth_m=depth_m,
            albedo=albedo,
            face_mask=scene["skin"],
            regions=scene["regions"],
            object_mask=scene["object"],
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
