"""Synthetic faces: identity and expression parameters to a local height field and maps.

A face lives on a regular grid in its own frame: ``u`` to the subject's left as seen by
the camera (image right), ``v`` up, ``w`` (the height) toward the viewer, all in mm, with
the origin at the centre of the head's ellipsoid. :class:`FaceModel` holds identity
parameters; :func:`build_face` adds a session's expression and returns
:class:`FaceGrid` (height, albedo, specular strength and roughness, region masks), which
the renderer ray-casts.

The procedural model sums a head ellipsoid with Gaussian features (brow ridge, eye
sockets, nose bridge/tip/alae, cheekbones, cheeks, lips, chin, jaw taper). Its spread
between people is tuned to that of real faces (per-point standard deviation of a few mm,
as the Surrey Face Model's PCA variances give), not a caricature.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

GRID_MM = 0.5
U_RANGE = (-100.0, 100.0)
V_RANGE = (-140.0, 130.0)
NO_SURFACE = -1000.0  # height of grid cells outside the head: far behind everything


@dataclass(frozen=True, eq=False)
class FaceGrid:
    """A face on its local grid (rows: v from top to bottom; columns: u left to right).

    Attributes
    ----------
    height : ndarray of shape (Gv, Gu)
        Height w toward the viewer in mm; ``NO_SURFACE`` outside the head.
    albedo, specular, roughness : ndarray of shape (Gv, Gu)
        Diffuse albedo, specular strength and Beckmann roughness.
    skin : ndarray of shape (Gv, Gu), bool
        Skin where photometric stereo applies (no hair, eyes or nostrils).
    hair : ndarray of shape (Gv, Gu), bool
    u0, v0, step : float
        Grid origin (u of column 0, v of row 0) and spacing in mm; v decreases with rows.
    """

    height: np.ndarray
    albedo: np.ndarray
    specular: np.ndarray
    roughness: np.ndarray
    skin: np.ndarray
    hair: np.ndarray
    u0: float
    v0: float
    step: float

    def local_normals(self) -> np.ndarray:
        """Unit normals (Gv, Gu, 3) of the height field in the face's axes (cached)."""
        cached = getattr(self, "_normals", None)
        if cached is not None:
            return cached
        from capture._synth_kernels import height_normals

        # Central differences; (0, 0, 0) where a neighbour has no surface.
        n = height_normals(np.ascontiguousarray(self.height), NO_SURFACE / 2, float(self.step))
        object.__setattr__(self, "_normals", n)
        return n

    def to_grid(self, u, v):
        """Grid (column, row) coordinates of local points (u, v) in mm."""
        return (np.asarray(u) - self.u0) / self.step, (self.v0 - np.asarray(v)) / self.step


def _grid():
    u = np.arange(U_RANGE[0], U_RANGE[1] + GRID_MM / 2, GRID_MM)
    v = np.arange(V_RANGE[1], V_RANGE[0] - GRID_MM / 2, -GRID_MM)
    return np.meshgrid(u, v)


# The procedural identity: name -> (mean, standard deviation between people). Feature
# tuples are (u, v, su, sv, amplitude) in mm.
_PARAMETERS = {
    "head_a": (78.0, 3.5),
    "head_b": (112.0, 4.5),
    "head_c": (92.0, 3.5),
    "jaw_taper": (0.28, 0.06),
    "front_flatness": (1.45, 0.12),
    "brow": ((28.0, 37.0, 15.0, 5.0, 4.0), (2.0, 2.0, 2.0, 1.0, 1.2)),
    "glabella": ((0.0, 33.0, 9.0, 7.0, 3.0), (0.0, 2.0, 1.5, 1.5, 1.0)),
    "socket": ((32.0, 22.0, 13.0, 9.0, -11.0), (2.0, 2.0, 1.5, 1.2, 2.5)),
    "eyeball": ((32.0, 21.0, 8.0, 5.0, 5.0), (2.0, 2.0, 0.8, 0.6, 1.0)),
    "bridge_v": (24.0, 2.5),
    "tip_v": (-8.0, 2.5),
    "tip_height": (24.0, 3.5),
    "nose_width": (8.5, 1.2),
    "ala": ((14.0, -11.0, 6.0, 5.0, 7.0), (1.8, 1.5, 1.0, 1.0, 1.5)),
    "cheekbone": ((42.0, 2.0, 14.0, 12.0, 6.0), (3.0, 3.0, 2.0, 2.0, 1.8)),
    "cheek": ((35.0, -24.0, 16.0, 14.0, 4.0), (3.0, 3.0, 2.5, 2.5, 1.5)),
    "upper_lip": ((0.0, -33.0, 17.0, 4.5, 6.0), (0.0, 2.0, 2.0, 0.8, 1.5)),
    "lower_lip": ((0.0, -44.0, 14.0, 4.5, 6.0), (0.0, 2.0, 2.0, 0.8, 1.5)),
    "chin": ((0.0, -70.0, 16.0, 10.0, 9.0), (0.0, 3.0, 2.5, 2.0, 2.5)),
    "sulcus": ((0.0, -55.0, 14.0, 4.0, -3.0), (0.0, 2.0, 2.0, 0.8, 1.0)),
    "temple": ((60.0, 30.0, 10.0, 20.0, -5.0), (3.0, 3.0, 2.0, 3.0, 1.5)),
    "hairline": (62.0, 8.0),
    "hair_curve": (0.006, 0.002),
    "skin_tone": (0.55, 0.09),
}
_ASYMMETRIC = ("brow", "socket", "eyeball", "ala", "cheekbone", "cheek", "temple")


@dataclass(frozen=True, eq=False)
class FaceModel:
    """Identity parameters of one synthetic person.

    Attributes
    ----------
    params : dict
        Procedural shape and appearance parameters (see ``_PARAMETERS``).
    texture_seed : int
        Seed of the person's albedo details (blemishes, skin texture, hair strands).
    mesh_height : ndarray or None
        With a PCA face model: the person's face as a height field on the local grid
        (NaN outside the mesh footprint), blended into the procedural head.
    mesh_vertices : ndarray of shape (N, 3) or None
        With a PCA face model: the person's neutral mesh (mm), to which a session's
        expression blendshapes are added.
    """

    params: dict
    texture_seed: int
    mesh_height: np.ndarray | None = None
    mesh_vertices: np.ndarray | None = None


def sample_identity(rng: np.random.Generator, pca_model: PcaFaceModel | None = None) -> FaceModel:
    """Draw one person: procedural parameters around the mean, or PCA coefficients."""
    params = {}
    for key, (mean, sd) in _PARAMETERS.items():
        if isinstance(mean, tuple):
            base = np.asarray(mean) + rng.normal(size=len(mean)) * np.asarray(sd)
            params[key] = base
            if key in _ASYMMETRIC:  # left and right differ a little, as in real faces
                params[key + "_asym"] = rng.normal(size=len(mean)) * np.asarray(sd) * 0.25
        else:
            params[key] = float(mean + rng.normal() * sd)
    params["skin_tone"] = float(np.clip(params["skin_tone"], 0.3, 0.8))
    mesh = verts = None
    if pca_model is not None:
        verts = pca_model.sample_vertices(rng)
        mesh = pca_model.rasterise(verts)
    return FaceModel(
        params=params, texture_seed=int(rng.integers(2**31)), mesh_height=mesh, mesh_vertices=verts
    )


def _gauss(U, V, u0, v0, su, sv, amp):
    # U and V are meshgrids: the Gaussian is separable, an outer product of two 1-D ones.
    gu = np.exp(-0.5 * ((U[0, :] - u0) / su) ** 2)
    gv = np.exp(-0.5 * ((V[:, 0] - v0) / sv) ** 2)
    return amp * np.outer(gv, gu)


def _darken(albedo, U, V, depth, u0, v0, sigma):
    """``albedo *= 1 - depth * gaussian`` in place, where it changes anything.

    The Gaussian (``_gauss`` with amplitude 1) is an outer product; where either factor
    is below 1e-17, ``depth * g`` (depth < 1) is below half the spacing of doubles just
    under 1, so the factor ``1 - depth * g`` is exactly 1. Only the window of rows and
    columns above that is multiplied: the same values as the full-grid product.
    """
    if not 0.0 <= depth < 1.0:
        raise ValueError(f"depth must be in [0, 1); got {depth}")
    gu = np.exp(-0.5 * ((U[0, :] - u0) / sigma) ** 2)
    gv = np.exp(-0.5 * ((V[:, 0] - v0) / sigma) ** 2)
    cols = np.flatnonzero(gu >= 1e-17)
    rows = np.flatnonzero(gv >= 1e-17)
    if cols.size == 0 or rows.size == 0:
        return
    c0, c1 = cols[0], cols[-1] + 1
    r0, r1 = rows[0], rows[-1] + 1
    albedo[r0:r1, c0:c1] *= 1.0 - depth * np.outer(gv[r0:r1], gu[c0:c1])


def _bilateral(U, V, p, key):
    f = p[key]
    a = p.get(key + "_asym", np.zeros(5))
    right = _gauss(U, V, f[0] + a[0], f[1] + a[1], f[2] + a[2], f[3] + a[3], f[4] + a[4])
    left = _gauss(U, V, -(f[0] - a[0]), f[1] - a[1], f[2] - a[2], f[3] - a[3], f[4] - a[4])
    return right + left


def _smooth_noise(rng, shape, sigma_px):
    noise = rng.normal(size=shape).astype(np.float32)
    k = int(4 * sigma_px) | 1
    out = cv2.GaussianBlur(noise, (k, k), sigma_px)
    return out / (out.std() + 1e-12)


def build_face(identity: FaceModel, expression: dict | None = None) -> FaceGrid:
    """Build the person's face on the local grid under a session's ``expression``.

    Parameters
    ----------
    identity : FaceModel
    expression : dict, optional
        ``smile`` (0..1), ``mouth_open`` (0..1), ``brow_raise`` (0..1).
    """
    expression = expression or {}
    smile = float(expression.get("smile", 0.0))
    mouth = float(expression.get("mouth_open", 0.0))
    brow_raise = float(expression.get("brow_raise", 0.0))
    p = _with_expression(identity.params, smile, mouth, brow_raise)
    U, V = _grid()
    height, r2 = _head_height(p, U, V, smile, mouth)
    inside = r2 < 1.0
    if identity.mesh_height is not None:
        height = _blend_mesh(height, identity.mesh_height)
    rng = np.random.default_rng(identity.texture_seed)
    hair, strands = _hair(p, U, V, inside, rng)
    hair_soft = cv2.GaussianBlur(hair.astype(np.float32), (0, 0), 4.0)
    height = height + hair_soft * 7.0 + hair * strands * 0.8
    height = np.where(inside, height, NO_SURFACE).astype(np.float32)
    albedo, lips, eyes, nostrils = _albedo(p, U, V, rng, hair, strands)
    specular, roughness = _gloss(U, V, rng, hair, lips)
    eyes_grown = cv2.dilate(eyes.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    skin = inside & ~hair & ~eyes_grown & ~nostrils & (r2 < 0.97)
    return FaceGrid(
        height=height,
        albedo=albedo,
        specular=specular,
        roughness=roughness,
        skin=skin,
        hair=hair & inside,
        u0=float(U[0, 0]),
        v0=float(V[0, 0]),
        step=GRID_MM,
    )


def _with_expression(params: dict, smile: float, mouth: float, brow_raise: float) -> dict:
    """A copy of the identity's parameters with the expression's features moved.

    The brow rises, the cheeks lift and the lips widen with a smile; the lower lip and
    the chin drop with an open mouth.
    """
    p = dict(params)
    brow = np.array(p["brow"], dtype=float)
    brow[1] += 3.0 * brow_raise
    p["brow"] = brow
    cheek = np.array(p["cheek"], dtype=float)
    cheek[4] += 2.5 * smile
    p["cheek"] = cheek
    ul = np.array(p["upper_lip"], dtype=float)
    ll = np.array(p["lower_lip"], dtype=float)
    ul[2] *= 1.0 + 0.25 * smile
    ll[2] *= 1.0 + 0.25 * smile
    ll[1] -= 4.0 * mouth
    p["upper_lip"], p["lower_lip"] = ul, ll
    chin = np.array(p["chin"], dtype=float)
    chin[1] -= 4.0 * mouth
    p["chin"] = chin
    return p


def _head_height(p: dict, U, V, smile: float, mouth: float):
    """The procedural head's height (Gv, Gu) in mm, and its ellipse radius squared.

    An ellipsoid (tapered toward the jaw, flattened in front) plus Gaussian features
    that fade toward the head's silhouette. ``r2`` < 1 inside the head.
    """
    # Terms that vary along one axis only are computed on one row (or column) and
    # broadcast: the same operations per grid point, on 1/401 (1/541) of the points.
    Vc = V[:, :1]
    a, b, c = p["head_a"], p["head_b"], p["head_c"]
    taper = 1.0 - p["jaw_taper"] * np.clip(-Vc / b, 0.0, 1.0) ** 2
    r2 = (U / (a * taper)) ** 2 + (V / b) ** 2
    base = c * np.sqrt(np.clip(1.0 - r2 ** p["front_flatness"], 0.0, None))

    feat = np.zeros_like(U)
    feat += _bilateral(U, V, p, "brow")
    feat += _gauss(U, V, *p["glabella"])
    feat += _bilateral(U, V, p, "socket")
    feat += _bilateral(U, V, p, "temple")
    feat += _bilateral(U, V, p, "cheekbone")
    feat += _bilateral(U, V, p, "cheek")
    feat += _nose(p, U, Vc)
    feat += _bilateral(U, V, p, "ala")
    _add_mouth(feat, p, U, V, smile, mouth)
    feat += _gauss(U, V, *p["chin"]) + _gauss(U, V, *p["sulcus"])

    # Features fade toward the head's silhouette so that the outline stays smooth.
    fade = np.clip((1.0 - r2) / 0.25, 0.0, 1.0)
    return base + feat * fade, r2


def _nose(p: dict, U, Vc):
    """The nose: a ridge rising from the bridge to the tip, then falling to the philtrum."""
    bridge_v, tip_v, tip_h, width = p["bridge_v"], p["tip_v"], p["tip_height"], p["nose_width"]
    t = np.clip((bridge_v - Vc) / (bridge_v - tip_v), 0.0, 1.0)
    along = np.where(Vc >= tip_v, 0.25 + 0.75 * t**1.3, np.exp(-0.5 * ((Vc - tip_v) / 5.0) ** 2))
    above = np.where(Vc > bridge_v, np.exp(-0.5 * ((Vc - bridge_v) / 6.0) ** 2), 1.0)
    sigma_u = width * (0.55 + 0.45 * t)
    return tip_h * along * above * np.exp(-0.5 * (U / sigma_u) ** 2)


def _add_mouth(feat, p: dict, U, V, smile: float, mouth: float) -> None:
    """Add (in place) the lips and the mouth line to the features ``feat``.

    The mouth's corners are lifted by a smile and its line lowered by an open mouth.
    """
    ul, ll = p["upper_lip"], p["lower_lip"]
    feat += _gauss(U, V, *ul) + _gauss(U, V, *ll)
    line_v = 0.5 * (ul[1] + ll[1])
    feat += _gauss(
        U, V, 0.0, line_v, 20.0 * (1 + 0.2 * smile), 1.5 + 2.0 * mouth, -3.0 - 8.0 * mouth
    )
    feat += _gauss(U, V, 21.0, line_v + 3.0, 4.0, 4.0, 3.0 * smile)
    feat += _gauss(U, V, -21.0, line_v + 3.0, 4.0, 4.0, 3.0 * smile)


def _blend_mesh(height, mesh):
    """``height`` with the face model's ``mesh`` (NaN outside it) blended in.

    The mesh takes over within 15 mm of its footprint's edge.
    """
    footprint = np.isfinite(mesh)
    dist = cv2.distanceTransform(footprint.astype(np.uint8), cv2.DIST_L2, 5) * GRID_MM
    wgt = np.clip(dist / 15.0, 0.0, 1.0)
    return np.where(footprint, wgt * np.nan_to_num(mesh) + (1 - wgt) * height, height)


def _hair(p: dict, U, V, inside, rng):
    """Hair above a curved hairline and on the sides of the upper head, and its strands.

    Returns (hair mask (Gv, Gu), strand noise (Gv, Gu)); draws the strands from ``rng``.
    """
    Ur, Vc = U[:1, :], V[:, :1]
    hairline = p["hairline"] + p["hair_curve"] * Ur**2 * 2.0
    hair = inside & ((Vc > hairline) | ((np.abs(Ur) > 0.84 * p["head_a"]) & (Vc > 5.0)))
    return hair, _smooth_noise(rng, U.shape, 1.2)


def _albedo(p: dict, U, V, rng, hair, strands):
    """The face's albedo (Gv, Gu) float32, with its lips, eyes and nostrils masks.

    Skin tone with smooth variation, darker brows, lips and nostrils, blemishes, eyes
    (white and iris) and hair; draws the variation, the blemishes and the hair's albedo
    from ``rng``, in that order.
    """
    Ur, Vc = U[:1, :], V[:, :1]
    albedo = np.full(U.shape, p["skin_tone"], dtype=np.float32)
    albedo *= 1.0 + 0.04 * _smooth_noise(rng, U.shape, 6.0)
    albedo *= 1.0 + 0.015 * _smooth_noise(rng, U.shape, 0.8)
    albedo *= 1.0 - 0.06 * (_bilateral(U, V, {"c": (35.0, -15.0, 14.0, 12.0, 1.0)}, "c") > 0.5)
    bf = p["brow"]
    brows = _gauss(U, V, bf[0], bf[1] + 2.5, bf[2], 3.2, 1.0) + _gauss(
        U, V, -bf[0], bf[1] + 2.5, bf[2], 3.2, 1.0
    )
    albedo *= 1.0 - 0.55 * np.clip(brows, 0, 1)
    ul, ll = p["upper_lip"], p["lower_lip"]
    lips = (
        _gauss(U, V, 0, ul[1], ul[2], ul[3] * 1.2, 1.0)
        + _gauss(U, V, 0, ll[1], ll[2], ll[3] * 1.2, 1.0)
    ) > 0.45
    albedo = np.where(lips, albedo * 0.78, albedo)
    for _ in range(int(rng.integers(15, 40))):
        bu, bv = rng.uniform(-60, 60), rng.uniform(-80, 55)
        s = rng.uniform(0.8, 2.0)
        _darken(albedo, U, V, rng.uniform(0.1, 0.3), bu, bv, s)
    eye_f = p["eyeball"]
    eyes = np.zeros(U.shape, dtype=bool)
    for sign in (1.0, -1.0):
        e = ((Ur - sign * eye_f[0]) / 13.0) ** 2 + ((Vc - eye_f[1]) / 5.5) ** 2 < 1.0
        eyes |= e
        iris = ((Ur - sign * eye_f[0]) / 5.0) ** 2 + ((Vc - eye_f[1]) / 5.0) ** 2 < 1.0
        albedo = np.where(e, 0.75, albedo)
        albedo = np.where(e & iris, 0.12, albedo)
    nostrils = np.zeros(U.shape, dtype=bool)
    for sign in (1.0, -1.0):
        nostrils |= ((Ur - sign * 6.5) / 3.5) ** 2 + ((Vc - (p["tip_v"] - 6.0)) / 2.2) ** 2 < 1.0
    albedo = np.where(nostrils, albedo * 0.3, albedo)
    hair_albedo = np.float32(np.clip(0.08 + 0.17 * rng.random(), 0.05, 0.3))
    albedo = np.where(hair, hair_albedo * (1.0 + 0.3 * strands), albedo)
    return np.clip(albedo, 0.02, 0.95).astype(np.float32), lips, eyes, nostrils


def _gloss(U, V, rng, hair, lips):
    """Specular strength and roughness (Gv, Gu) float32; the skin's oiliness from ``rng``.

    The T-zone (forehead and nose) is oilier and smoother; hair and lips differ.
    """
    oil = float(np.clip(0.11 + 0.03 * rng.normal(), 0.04, 0.2))
    tzone = np.clip(_gauss(U, V, 0, 45, 35, 14, 1.0) + _gauss(U, V, 0, 5, 10, 22, 1.0), 0, 1)
    specular = (oil * (1.0 + 1.2 * tzone)).astype(np.float32)
    roughness = (0.38 - 0.1 * tzone).astype(np.float32)
    specular = np.where(hair, 0.15, specular).astype(np.float32)
    roughness = np.where(hair, 0.2, roughness).astype(np.float32)
    specular = np.where(lips, specular * 1.4, specular).astype(np.float32)
    return specular, roughness


class PcaFaceModel:
    """The Surrey Face Model (shape only) as used for statistically realistic identities.

    Reads ``sfm_shape_3448.npz`` (``mean`` (N, 3) mm, ``orthonormal_basis`` (N, 3, K),
    ``eigenvalues`` (K,), ``triangles`` (T, 3)) from the folder given. A person is
    ``mean + basis @ (c * sqrt(eigenvalues))`` with ``c ~ N(0, 1)``.
    """

    FILE = "sfm_shape_3448.npz"

    def __init__(self, path):
        path = Path(path)
        file = path / self.FILE if path.is_dir() else path
        if not file.is_file():
            raise FileNotFoundError(
                f"face model not found: {file} (expected {self.FILE} in the folder)"
            )
        try:
            data = np.load(file)
            self.mean = np.asarray(data["mean"], dtype=np.float64)
            self.basis = np.asarray(data["orthonormal_basis"], dtype=np.float64)
            self.eigenvalues = np.asarray(data["eigenvalues"], dtype=np.float64)
            self.triangles = np.asarray(data["triangles"], dtype=np.int64)
            # Expression blendshapes (E, N, 3) mm, where the file has them.
            self.expressions = (
                np.asarray(data["expression_deformations"], dtype=np.float64)
                if "expression_deformations" in data
                else None
            )
            self.expression_names = (
                tuple(str(v) for v in data["expression_names"])
                if "expression_names" in data
                else ()
            )
        except (KeyError, ValueError, OSError) as exc:
            raise ValueError(f"face model {file} is not a Surrey Face Model npz: {exc}") from None
        n = self.mean.shape[0]
        if self.basis.shape[:2] != (n, 3) or self.basis.shape[2] != self.eigenvalues.shape[0]:
            raise ValueError(
                f"face model {file}: basis shape {self.basis.shape} does not match mean {self.mean.shape}"
            )
        self.path = file
        U, V = _grid()
        self._shape = U.shape

    def sample_vertices(self, rng: np.random.Generator) -> np.ndarray:
        """Vertices (N, 3) in mm of a person with coefficients drawn from N(0, 1)."""
        coeffs = rng.normal(size=self.eigenvalues.shape[0]) * np.sqrt(self.eigenvalues)
        return self.mean + self.basis @ coeffs

    def with_expression(self, identity: FaceModel, weights) -> FaceModel:
        """``identity`` with its mesh moved by the blendshapes ``weights`` (E,) and rasterised."""
        if self.expressions is None:
            raise ValueError(f"face model {self.path} has no expression blendshapes")
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.expressions.shape[0],) or identity.mesh_vertices is None:
            raise ValueError(
                f"expression weights must have shape ({self.expressions.shape[0]},) for a "
                f"person of this face model; got {w.shape}"
            )
        verts = identity.mesh_vertices + np.tensordot(w, self.expressions, axes=1)
        return FaceModel(
            identity.params, identity.texture_seed, self.rasterise(verts), identity.mesh_vertices
        )

    def rasterise(self, verts: np.ndarray) -> np.ndarray:
        # Model coordinates: x right, y up, z toward the viewer (mm); the nose tip is near
        # z = 0. Place the mesh on the procedural head: its eye line at the head's socket
        # height and its cheeks on the ellipsoid's front (z offset).
        from scipy.interpolate import LinearNDInterpolator

        x = verts[:, 0]
        y = verts[:, 1] - 8.0
        z = verts[:, 2] + _PARAMETERS["head_c"][0] + 28.0
        U, V = _grid()
        interp = LinearNDInterpolator(np.column_stack([x, y]), z)
        height = interp(U, V)
        cols = (x - U_RANGE[0]) / GRID_MM
        rows = (V_RANGE[1] - y) / GRID_MM
        pts = np.round(np.column_stack([cols, rows]) * 16).astype(np.int32)
        footprint = np.zeros(self._shape, dtype=np.uint8)
        cv2.fillPoly(footprint, [pts[t] for t in self.triangles], 1, lineType=cv2.LINE_8, shift=4)
        height[footprint == 0] = np.nan
        return height
