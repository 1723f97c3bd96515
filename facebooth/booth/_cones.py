"""Illumination-cone templates in the booth: stored at enrolment, searched with one photo.

A cone template is built from the aligned face of a booth capture (albedo, normals and
height on the canonical G x G grid of :func:`recognition.align_face`): the extreme-ray
images ``max(B s, 0)`` with cast shadows for light directions over the whole sphere, plus
the albedo image (the face under uniform room light), as in :func:`recognition.cone_template`.

What the gallery stores (kind ``"cone"``) is one float32 matrix of shape
``(G * G, 4 + n_generators)``, one row per grid cell in row-major order:

- column 0: the template's mask (1 on the face, 0 elsewhere);
- columns 1-3: the cell's canonical point ``(u, v, w)`` in mm (x right, y up, z out of
  the face, origin at the nose tip; 0 outside the mask);
- columns 4...: the generators (the extreme rays, then the albedo image; 0 outside).

The rays are stored rather than only the k-D basis because a photo cannot be put on the
canonical grid without the face's 3-D shape (the pose of a 2-D photo is found by fitting
the candidate's surface, see below), and because the rays give both distances: the exact
cone distance by NNLS and the PCA subspace (refitted from the rays at load time, a
deterministic SVD) for the fast projection. The gallery alone is therefore enough for
:func:`identify_image`; the version string states every parameter of the construction.

A photo (one ordinary grey image, e.g. a 640 x 480 camera frame under an unknown lamp) is
brought onto a candidate's grid in two steps. The face boxes of :func:`capture.photo_crops`
(Haar cascade on the photo and on lamp-flattened variants, the bright component as the
last resort, method recorded) give the face's place and size. Then
(:func:`recognition.photo_to_grid`) the candidate's canonical surface points
are projected into the photo under a pose (image position of the nose tip, scale, yaw,
pitch, roll; orthographic camera at the face's scale), the photo is sampled there, and
the pose is the one that minimises the photo's distance to the candidate's cone subspace
(a coarse search over position and scale, then bounded non-linear least squares on the
projection residual). Because the pose is fitted to the candidate's own 3-D face, pose
(up to the booth's ±10 degrees) and lighting are removed together; the eyes and nose
need no separate detector (the nose tip is the grid's origin).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from _checks import check_array, check_option
from capture import photo_crops
from gallery_db import TemplateData
from recognition import (
    ConeTemplate,
    cone_distance,
    cone_template_from_rays,
    extreme_rays,
    initial_pose,
    photo_to_grid,
    prepare_photo,
)

CONE_KIND = "cone"
N_RAYS = 80
DIMS = 11
HEIGHT_SCALE = 0.7
_HEADER = 4
METHODS = ("subspace", "cone")
# Decision threshold on the distance when the gallery stores none: near the equal-error
# point of known/unknown measured by ``facebooth bench identify-image`` (20 people, 100
# photos, 10 stranger photos, seed 0, subspace distance: EER 0.126 at distance 0.112).
DEFAULT_DISTANCE_THRESHOLD = 0.10


def cone_version(grid_size: int, *, n_rays=N_RAYS, dims=DIMS, height_scale=HEIGHT_SCALE) -> str:
    """The template version ``cone-v1.r{rays}.d{dims}.h{height scale in %}.g{grid}``.

    E.g. ``cone-v1.r80.d11.h70.g64``: 80 rays, 11-D subspace, shadow-test height x 0.70,
    64 x 64 grid.
    """
    return (
        f"cone-v1.r{int(n_rays)}.d{int(dims)}.h{int(round(100 * float(height_scale)))}"
        f".g{int(grid_size)}"
    )


def cone_template_data(
    aligned, *, n_rays=N_RAYS, dims=DIMS, height_scale=HEIGHT_SCALE, shadow_method="numba"
) -> TemplateData:
    """The cone template of one aligned booth capture, ready for the gallery.

    Parameters
    ----------
    aligned : recognition.AlignedFace
        The capture on the canonical G x G grid (normals, albedo, height in mm, mask).
    n_rays : int
        Extreme rays, light directions spread uniformly over the sphere.
    dims : int
        Dimension of the PCA subspace used for the fast distance (stated in the version;
        the subspace itself is refitted from the rays when loaded).
    height_scale : float
        Height factor of the cast-shadow test (< 1 flattens the surface a little, which
        the Yale B prototype found to help).
    shadow_method : {"numba", "numpy"}
        Cast-shadow tracer.

    Returns
    -------
    TemplateData
        Kind ``"cone"``, version :func:`cone_version`, float32 matrix of shape
        ``(G * G, 4 + n_rays + 1)`` laid out as the module docstring says.
    """
    check_option("shadow_method", shadow_method, ("numba", "numpy"))
    mask = np.asarray(aligned.mask, dtype=bool)
    G = mask.shape[0]
    if mask.ndim != 2 or mask.shape != (G, G):
        raise ValueError(f"aligned.mask must have shape (G, G); got {mask.shape}")
    if mask.sum() < 50:
        raise ValueError(f"aligned face covers only {int(mask.sum())} grid cells; need 50")
    spacing = float(aligned.spacing_mm)
    albedo = np.asarray(aligned.albedo, dtype=np.float64)
    height = np.asarray(aligned.height, dtype=np.float64)
    rays, _ = extreme_rays(
        albedo,
        np.asarray(aligned.normals, dtype=np.float64),
        height / spacing,  # grid units for the shadow tracer
        mask,
        n_rays=n_rays,
        shadows="cast",
        height_scale=height_scale,
        shadow_method=shadow_method,
    )
    gens = np.concatenate([rays, np.where(mask, albedo, np.nan)[None]], axis=0)
    u0, v0 = aligned.origin_mm
    jj, ii = np.meshgrid(np.arange(G), np.arange(G))
    u = u0 + jj * spacing
    v = v0 - ii * spacing
    cols = [mask, u, v, height] + list(gens)
    out = np.stack([np.where(mask, np.nan_to_num(c, nan=0.0), 0.0).ravel() for c in cols], axis=1)
    version = cone_version(G, n_rays=n_rays, dims=dims, height_scale=height_scale)
    return TemplateData(CONE_KIND, version, out.astype(np.float32))


@dataclass(frozen=True)
class BoothCone:
    """A stored cone template, unpacked.

    Attributes
    ----------
    subject : str
    template_id, capture_id : int
    cone : recognition.ConeTemplate
        Generators and k-D basis on the mask's pixels.
    points_mm : ndarray of shape (P, 3)
        Canonical (u, v, w) of the mask's pixels, row-major.
    """

    subject: str
    template_id: int
    capture_id: int
    cone: ConeTemplate
    points_mm: np.ndarray


def _parse_version(version: str) -> dict:
    head, *fields = str(version).split(".")
    parts = {f[:1]: f[1:] for f in fields if f[:1].isalpha()}
    try:
        if head != "cone-v1":
            raise KeyError(head)
        return {"dims": int(parts["d"]), "grid": int(parts["g"])}
    except (KeyError, ValueError):
        raise ValueError(f"cone template version {version!r} is not cone-v1.r*.d*.h*.g*") from None


def unpack_template(matrix, version: str, *, subject="", template_id=-1, capture_id=-1):
    """A :class:`BoothCone` from a stored matrix of shape (G * G, 4 + n_generators)."""
    info = _parse_version(version)
    G = info["grid"]
    m = check_array("matrix", matrix, ndim=2, finite=True)
    if m.shape[0] != G * G or m.shape[1] < _HEADER + 2:
        raise ValueError(f"matrix must have shape ({G * G}, >= {_HEADER + 2}); got {m.shape}")
    mask = (m[:, 0] > 0.5).reshape(G, G)
    points = m[mask.ravel(), 1:4].astype(np.float64)
    gens = m[:, _HEADER:].T.reshape(-1, G, G).astype(np.float64)
    gens = np.where(mask[None], gens, np.nan)
    cone = cone_template_from_rays(gens, mask, dims=info["dims"])
    return BoothCone(str(subject), int(template_id), int(capture_id), cone, points)


def load_cones(gallery, version: str | None = None) -> list[BoothCone]:
    """Every cone template of the gallery (of ``version``, default: the only one stored)."""
    if version is None:
        version = _stored_version(gallery)
    stored = gallery.templates(CONE_KIND, version)
    return [
        unpack_template(
            t.data, version, subject=t.subject_id, template_id=t.id, capture_id=t.capture_id
        )
        for t in stored
    ]


# -- identification -------------------------------------------------------------------------
@dataclass(frozen=True)
class ImageMatch:
    """One candidate of :func:`identify_image`.

    ``distance`` is the relative distance of the photo to the candidate's cone subspace
    (or cone) at the fitted pose, in [0, 1], lower is better; ``similarity`` is
    ``1 - distance`` (higher is better; the score stored in the identify event).
    """

    subject: str
    distance: float
    similarity: float
    template_id: int
    pose: dict


@dataclass(frozen=True)
class ImageIdentification:
    """A 1:N search with one photo: candidates best first, the decision, the event.

    ``threshold`` is on the distance (known when the best distance is at most it).
    """

    candidates: tuple
    crops: tuple
    decision: str
    threshold: float
    threshold_source: str
    event_id: int | None
    version: str


def image_hash(image) -> str:
    """SHA-256 of the photo's pixel values and shape."""
    a = np.ascontiguousarray(image)
    h = hashlib.sha256(str((a.shape, a.dtype.str)).encode())
    h.update(a.tobytes())
    return h.hexdigest()


def rank_photo(
    image,
    cones,
    *,
    px_per_mm=None,
    method="subspace",
    crop=None,
    top_k=None,
):
    """Distances of a photo to every cone template, best first (pure: no gallery).

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Linear grey photo (rows grow downward).
    cones : sequence of BoothCone
        On one grid.
    px_per_mm : float, optional
        Nominal image scale at the face (e.g. ``1 / rig.mm_per_pixel()``); default from
        the face box.
    method : {"subspace", "cone"}
        Final distance at the fitted pose: to the k-D subspace, or to the cone by NNLS.
    crop : capture.Crop, optional
        The face box (default :func:`capture.crop_face` on the image).
    top_k : int, optional

    Returns
    -------
    matches : list of ImageMatch
        Best (lowest distance) first; the best template per subject only.
    crops : list of capture.Crop
        The face boxes the pose search started from.
    """
    check_option("method", method, METHODS)
    cones = list(cones)
    if not cones:
        raise ValueError("cones must hold at least one template")
    img = check_array("image", image, ndim=2, finite=True)
    crops = photo_crops(img) if crop is None else [crop]
    starts = [initial_pose(c, px_per_mm=px_per_mm) for c in crops]
    spacing = _spacing(cones[0])
    photo = prepare_photo(img, spacing, float(np.exp(starts[0][2])))
    best = {}
    for t in cones:
        fits = [photo_to_grid(photo, t.cone, t.points_mm, s0) for s0 in starts]
        k = int(np.argmin([f.subspace_distance for f in fits]))
        fit = fits[k]
        if method == "cone":
            d = float(cone_distance(t.cone, np.nan_to_num(fit.grid_image))[0])
        else:
            d = fit.subspace_distance
        if t.subject not in best or d < best[t.subject].distance:
            c, r, logk, yaw, pitch, roll = fit.pose
            best[t.subject] = ImageMatch(
                t.subject,
                d,
                1.0 - d,
                t.template_id,
                {
                    "nose_tip_px": [float(r), float(c)],
                    "px_per_mm": float(np.exp(logk)),
                    "yaw": float(np.rad2deg(yaw)),
                    "pitch": float(np.rad2deg(pitch)),
                    "roll": float(np.rad2deg(roll)),
                    "start": crops[k].method,
                },
            )
    ranked = sorted(best.values(), key=lambda m: (m.distance, m.subject))
    return (ranked[:top_k] if top_k else ranked), crops


def _spacing(cone: BoothCone) -> float:
    p = cone.points_mm
    if len(p) < 2:
        raise ValueError("template covers fewer than 2 grid cells")
    du = np.diff(np.unique(np.round(p[:, 0], 4)))
    return float(np.min(du)) if du.size else 1.0


def distance_threshold(gallery, version: str) -> tuple[float, str]:
    """The decision threshold on the cone distance: the gallery's, else the default.

    A threshold stored with ``gallery.set_threshold("cone", version, value)`` is on the
    similarity ``1 - distance``; without one, :data:`DEFAULT_DISTANCE_THRESHOLD` applies.
    """
    from gallery_db import NotFoundError

    try:
        stored = gallery.threshold(CONE_KIND, version)
    except NotFoundError:
        return DEFAULT_DISTANCE_THRESHOLD, "default"
    return 1.0 - float(stored.value), "gallery"


def identify_image(
    gallery,
    image,
    *,
    top_k: int = 5,
    px_per_mm=None,
    method: str = "subspace",
    booth_id=None,
    rig=None,
    version=None,
) -> ImageIdentification:
    """Identify one ordinary grey photo against the gallery's cone templates.

    Parameters
    ----------
    gallery : gallery_db.Gallery
    image : ndarray of shape (H, W)
        Linear grey photo, rows downward.
    top_k : int
        Candidates to return and record.
    px_per_mm : float, optional
        Nominal scale at the face (``1 / rig.mm_per_pixel()``); default from the face box.
    method : {"subspace", "cone"}
        Final distance (see :func:`rank_photo`).
    booth_id, rig : str, optional
        Recorded in the event.
    version : str, optional
        Template version (default: the only cone version stored).

    Returns
    -------
    ImageIdentification
        The identify event (template kind ``"cone"``) is stored with the candidates'
        similarities ``1 - distance`` as scores.
    """
    if int(top_k) < 1:
        raise ValueError(f"top_k must be at least 1; got {top_k!r}")
    cones = load_cones(gallery, version)
    version = version or _stored_version(gallery)
    matches, crops = rank_photo(image, cones, px_per_mm=px_per_mm, method=method, top_k=top_k)
    threshold, source = distance_threshold(gallery, version)
    decision = "known" if matches[0].distance <= threshold else "unknown"
    event = gallery.record_identification(
        [(m.subject, m.similarity) for m in matches],
        decision=decision,
        threshold=1.0 - threshold,
        capture_hash=image_hash(image),
        booth_id=booth_id,
        rig=rig,
        template_kind=CONE_KIND,
        template_version=version,
    )
    return ImageIdentification(
        tuple(matches),
        tuple(c.to_dict() for c in crops),
        decision,
        threshold,
        source,
        event,
        version,
    )


def _stored_version(gallery) -> str:
    versions = sorted({v for k, v, _s, _n in gallery.template_kinds() if k == CONE_KIND})
    if not versions:
        raise ValueError("the gallery holds no cone templates: enrol people first")
    if len(versions) > 1:
        raise ValueError(f"the gallery holds several cone template versions {versions}; give one")
    return versions[0]
