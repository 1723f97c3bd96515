"""The booth's recognition side: calibrations and models in the gallery, templates,
enrolment, identification and verification.

Everything here goes through :class:`gallery_db.Gallery`; the array work is done by
:mod:`recognition` and :mod:`facebooth.booth._walker`.
"""

from __future__ import annotations

import datetime as dt
import hashlib
from dataclasses import dataclass

import numpy as np

from capture import FrameSet
from facebooth._command import jsonable
from facebooth.booth._calibration_io import check_figures
from gallery_db import CaptureData, Gallery, TemplateData
from recognition import (
    CosineMatcher,
    EuclideanMatcher,
    Identification,
    NormalMapDescriptor,
    WithinScatterMatcher,
    align_face,
    threshold_at_fmr,
)
from reconstruct import Calibration, Reconstruction

TEMPLATE_KIND = "normals"
MATCHERS = {
    "within_scatter": WithinScatterMatcher,
    "cosine": CosineMatcher,
    "euclidean": EuclideanMatcher,
}
CALIBRATION_ARRAYS = ("coefficients", "table_normals", "table_signatures", "residuals")
_EVENT_CONTEXT = (
    "threshold",
    "capture_hash",
    "booth_id",
    "rig",
    "template_kind",
    "template_version",
    "occurred_at",
)


# -- calibrations -------------------------------------------------------------------------
def store_calibration(gallery: Gallery, calibration: Calibration, *, activate: bool = True) -> int:
    """Store an EBPS calibration as the rig's (active) calibration.

    A calibration with a NaN or infinite figure (fit residuals, coefficients, table) is
    refused before anything is stored.
    """
    check_figures(calibration, f"calibration for rig {calibration.rig!r}")
    arrays = {name: np.asarray(getattr(calibration, name)) for name in CALIBRATION_ARRAYS}
    meta = {
        "created": calibration.created,
        "light_ids": list(calibration.light_ids),
        "sphere": jsonable(calibration.sphere, nan_as_none=False),
        "meta": jsonable(calibration.meta, nan_as_none=False),
    }
    return gallery.store_calibration(
        calibration.rig, calibration.degree, arrays, meta=meta, activate=activate
    )


def load_calibration(gallery: Gallery, rig: str) -> tuple[Calibration, int]:
    """The rig's active calibration and its id (a clear error when there is none)."""
    stored = gallery.active_calibration(rig)
    meta = dict(stored.meta)
    where = f"calibration {stored.id} of rig {stored.rig!r} in the gallery"
    try:
        cal = Calibration(
            rig=stored.rig,
            degree=stored.degree,
            **{name: stored.arrays[name] for name in CALIBRATION_ARRAYS},
            created=meta.get("created", stored.created_at.isoformat()),
            light_ids=tuple(meta.get("light_ids", ())),
            sphere=meta.get("sphere", {}),
            meta=meta.get("meta", {}),
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    check_figures(cal, where)
    return cal, stored.id


# -- models ----------------------------------------------------------------------------------
@dataclass
class BoothModels:
    """The trained descriptor, the matcher and the decision threshold of a gallery."""

    descriptor: NormalMapDescriptor
    matcher: object
    matcher_name: str
    threshold: float
    target_fmr: float
    descriptor_id: int | None = None
    matcher_id: int | None = None

    @property
    def template_version(self) -> str:
        """Templates are valid for this trained descriptor only (code version and model id)."""
        code = self.descriptor.version.replace("/", ":")
        return f"{code}+m{self.descriptor_id}" if self.descriptor_id is not None else code


def align(reconstruction: Reconstruction):
    """The reconstruction on the canonical face grid."""
    return align_face(
        reconstruction.height,
        reconstruction.normals,
        reconstruction.mask,
        reconstruction.mm_per_pixel,
        reconstruction.albedo,
    )


def train_models(
    aligned_faces,
    labels,
    *,
    matcher: str = "within_scatter",
    target_fmr: float = 1e-3,
    holdout: float = 0.3,
    seed: int = 0,
) -> BoothModels:
    """Learn the descriptor and the matcher from a training population; set the threshold.

    The people are split: the descriptor and matcher learn from ``1 - holdout`` of them,
    the threshold for ``target_fmr`` is measured on the held-out people's mated and
    non-mated comparisons (scores on the training people themselves would be optimistic).

    Parameters
    ----------
    aligned_faces : sequence of AlignedFace
    labels : array_like of shape (n,)
        Person of each face; each person needs at least two captures.
    """
    if matcher not in MATCHERS:
        raise ValueError(f"matcher must be one of {sorted(MATCHERS)}; got {matcher!r}")
    labels = np.asarray([str(v) for v in labels])
    people = check_population(labels)
    rng = np.random.default_rng(seed)
    n_hold = int(round(holdout * people.size)) if holdout > 0 else 0
    n_hold = min(max(n_hold, 2 if holdout > 0 else 0), people.size - 2)
    held = set(rng.choice(people, size=n_hold, replace=False).tolist()) if n_hold else set()
    fit_idx = [i for i, y in enumerate(labels) if y not in held]
    hold_idx = [i for i, y in enumerate(labels) if y in held]
    faces = list(aligned_faces)
    descriptor = NormalMapDescriptor().fit([faces[i] for i in fit_idx], labels[fit_idx])
    # a face covering too little of the support the others defined cannot be described
    covered = descriptor.support_coverage(faces) >= float(descriptor.min_valid)
    fit_idx = [i for i in fit_idx if covered[i]]
    hold_idx = [i for i in hold_idx if covered[i]]
    X_fit = descriptor.transform([faces[i] for i in fit_idx])
    m = _make_matcher(matcher, descriptor).fit(X_fit, labels[fit_idx])
    if hold_idx:
        X_hold = descriptor.transform([faces[i] for i in hold_idx])
        y_hold = labels[hold_idx]
    else:
        X_hold, y_hold = X_fit, labels[fit_idx]
    scores = m.score(X_hold, X_hold)
    same = y_hold[:, None] == y_hold[None, :]
    upper = np.triu(np.ones_like(same), k=1)
    op = threshold_at_fmr(scores[same & upper], scores[~same & upper], target_fmr)
    return BoothModels(descriptor, m, matcher, float(op.threshold), float(target_fmr))


def check_population(labels) -> np.ndarray:
    """The people of a training population; ValueError unless it is large enough.

    Training needs at least 4 people captured at least twice each (the descriptor and
    the matcher learn from some, the threshold is measured on the others).

    Parameters
    ----------
    labels : array_like of shape (n,)
        The person of each capture.

    Returns
    -------
    people : ndarray of str
        The distinct people, sorted.
    """
    labels = np.asarray([str(v) for v in labels])
    people, counts = np.unique(labels, return_counts=True)
    if people.size < 4 or np.any(counts < 2):
        raise ValueError(
            f"training needs at least 4 people captured at least twice each; got {people.size} "
            f"people, {int(np.sum(counts < 2))} captured once"
        )
    return people


def _make_matcher(name: str, descriptor: NormalMapDescriptor):
    if name == "within_scatter":
        return WithinScatterMatcher(groups=descriptor.feature_groups_)
    return MATCHERS[name]()


def store_models(gallery: Gallery, models: BoothModels) -> BoothModels:
    """Store the models as the gallery's active ones, and the threshold with them."""
    state = models.descriptor.get_state()
    models.descriptor_id = gallery.store_model(
        "descriptor", "normal-map", state["version"], state["arrays"], meta=state["meta"]
    )
    mstate = models.matcher.get_state()
    models.matcher_id = gallery.store_model(
        "matcher",
        models.matcher_name,
        mstate["kind"],
        mstate["arrays"],
        meta={"params": mstate["params"], "descriptor_id": models.descriptor_id},
    )
    gallery.set_threshold(
        TEMPLATE_KIND, models.template_version, models.threshold, target_fmr=models.target_fmr
    )
    gallery.set_descriptor_version(TEMPLATE_KIND, models.template_version)
    return models


def load_models(gallery: Gallery) -> BoothModels:
    """The gallery's active descriptor, matcher and threshold."""
    d = gallery.active_model("descriptor")
    m = gallery.active_model("matcher")
    descriptor = NormalMapDescriptor.from_state(d.state())
    cls = MATCHERS.get(m.name)
    if cls is None:
        raise ValueError(f"the gallery's matcher model {m.name!r} is unknown to this facebooth")
    mstate = {"kind": m.version, "params": m.meta.get("params", {}), "arrays": dict(m.arrays)}
    matcher = cls.from_state(mstate)
    version = f"{descriptor.version.replace('/', ':')}+m{d.id}"
    thr = gallery.threshold(TEMPLATE_KIND, version)
    return BoothModels(
        descriptor, matcher, m.name, float(thr.value), float(thr.target_fmr or 0.0), d.id, m.id
    )


# -- templates, enrolment, search -----------------------------------------------------------
def frameset_hash(frameset: FrameSet) -> str:
    """SHA-256 of a frame set's content (frames, dark frame, light ids)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(frameset.frames).tobytes())
    if frameset.dark is not None:
        h.update(np.ascontiguousarray(frameset.dark).tobytes())
    h.update("\0".join(frameset.light_ids).encode())
    return h.hexdigest()


def face_vector(reconstruction: Reconstruction, models: BoothModels, *, aligned=None) -> np.ndarray:
    """The normal-map descriptor of a reconstruction, float32 of shape (d,).

    ``aligned`` (the reconstruction's :func:`align` result) saves aligning it again.
    """
    if aligned is None:
        aligned = align(reconstruction)
    return models.descriptor.transform([aligned])[0].astype(np.float32)


def capture_data(
    frameset: FrameSet,
    reconstruction: Reconstruction,
    vector: np.ndarray,
    models: BoothModels,
    *,
    calibration_id: int | None,
    session: str | None = None,
    booth_id: str | None = None,
    source_path=None,
    extra_templates=(),
) -> CaptureData:
    """What the gallery stores of one enrolled capture: its hash, quality and templates."""
    quality = {k: float(v) for k, v in reconstruction.quality.items() if isinstance(v, int | float)}
    templates = (TemplateData(TEMPLATE_KIND, models.template_version, vector), *extra_templates)
    return CaptureData(
        content_hash=frameset_hash(frameset),
        rig=frameset.rig,
        templates=templates,
        session=session,
        booth_id=booth_id,
        calibration_id=calibration_id,
        quality=quality,
        source_path=str(source_path) if source_path is not None else None,
    )


@dataclass(frozen=True)
class SearchResult:
    """A 1:N search: candidates best first, the decision at the stored threshold.

    ``candidates`` is a tuple of :class:`recognition.Candidate` (subject, score, rank).
    """

    candidates: tuple
    decision: str
    threshold: float
    event_id: int | None


def search(
    gallery: Gallery, vector: np.ndarray, models: BoothModels, *, top_k: int = 5
) -> Identification:
    """The matcher's 1:N search of a probe vector at the models' threshold."""
    tm = gallery.template_matrix(TEMPLATE_KIND, models.template_version)
    if tm.matrix.shape[0] == 0:
        raise ValueError(
            "the gallery has no enrolled templates for the active descriptor: enrol people first"
        )
    return models.matcher.identify(
        vector[None, :],
        tm.matrix,
        np.asarray(tm.subject_ids),
        top_k=top_k,
        threshold=models.threshold,
    )[0]


def _event_context(frameset: FrameSet, models: BoothModels, booth_id, occurred_at) -> dict:
    """What every identify and verify event records besides its result (JSON's types)."""
    when = occurred_at if occurred_at is not None else dt.datetime.now(dt.UTC)
    return {
        "threshold": models.threshold,
        "capture_hash": frameset_hash(frameset),
        "booth_id": booth_id,
        "rig": frameset.rig,
        "template_kind": TEMPLATE_KIND,
        "template_version": models.template_version,
        "occurred_at": when.isoformat(),
    }


def identify_event(
    gallery: Gallery,
    frameset: FrameSet,
    vector: np.ndarray,
    models: BoothModels,
    *,
    top_k: int = 5,
    booth_id=None,
    occurred_at: dt.datetime | None = None,
) -> tuple[SearchResult, dict]:
    """Search; the result (without an event id) and the identify event to store.

    The event is a dict of JSON's types (see :func:`store_event`), so that it can be kept
    in an outbox when the gallery cannot store it.
    """
    found = search(gallery, vector, models, top_k=top_k)
    decision = "known" if found.known else "unknown"
    event = {
        "kind": "identify",
        "candidates": [[c.subject, float(c.score)] for c in found.candidates],
        "decision": decision,
        **_event_context(frameset, models, booth_id, occurred_at),
    }
    return SearchResult(found.candidates, decision, models.threshold, None), event


def verify_event(
    gallery: Gallery,
    subject_id: str,
    frameset: FrameSet,
    vector: np.ndarray,
    models: BoothModels,
    *,
    booth_id=None,
    occurred_at: dt.datetime | None = None,
) -> tuple[dict, dict]:
    """1:1: the probe's best score against the claimed subject's templates.

    Returns the result (``event_id`` None) and the verify event to store (see
    :func:`store_event`).
    """
    tm = gallery.template_matrix(TEMPLATE_KIND, models.template_version, subject_ids=[subject_id])
    if tm.matrix.shape[0] == 0:
        raise ValueError(f"subject {subject_id!r} has no template for the active descriptor")
    score = float(models.matcher.score(vector[None, :], tm.matrix).max())
    decision = "accept" if score >= models.threshold else "reject"
    event = {
        "kind": "verify",
        "subject_id": subject_id,
        "score": score,
        "decision": decision,
        **_event_context(frameset, models, booth_id, occurred_at),
    }
    result = {
        "subject": subject_id,
        "score": score,
        "decision": decision,
        "threshold": models.threshold,
        "event_id": None,
    }
    return result, event


def failed_capture_event(
    reason: str,
    stage: str,
    frameset: FrameSet,
    path,
    *,
    subject_id=None,
    booth_id=None,
    occurred_at: dt.datetime | None = None,
) -> dict:
    """The failed-capture event of a refused frame set (see :func:`store_event`).

    ``subject_id`` is the subject the capture was for; the gallery links it only when
    that subject is enrolled.
    """
    when = occurred_at if occurred_at is not None else dt.datetime.now(dt.UTC)
    return {
        "kind": "failed_capture",
        "decision": "refused",
        "reason": reason,
        "stage": stage,
        "capture_hash": frameset_hash(frameset),
        "source_path": str(path),
        "booth_id": booth_id,
        "rig": frameset.rig,
        "subject_id": subject_id,
        "occurred_at": when.isoformat(),
    }


EVENT_FIELDS = {
    "identify": ("kind", "candidates", "decision", *_EVENT_CONTEXT),
    "verify": ("kind", "subject_id", "score", "decision", *_EVENT_CONTEXT),
    "failed_capture": (
        "kind",
        "decision",
        "reason",
        "stage",
        "capture_hash",
        "source_path",
        "booth_id",
        "rig",
        "subject_id",
        "occurred_at",
    ),
}
"""The keys of the events of :func:`identify_event`, :func:`verify_event` and
:func:`failed_capture_event`."""


def store_event(gallery: Gallery, event: dict) -> int:
    """Store an event made by :func:`identify_event`, :func:`verify_event` or
    :func:`failed_capture_event`.

    Returns the event's id. The gallery checks the values; a key that does not belong to
    the event's kind is refused.
    """
    kind = event.get("kind") if isinstance(event, dict) else None
    if kind not in EVENT_FIELDS:
        raise ValueError(f"event 'kind' must be one of {sorted(EVENT_FIELDS)}; got {kind!r}")
    if set(event) != set(EVENT_FIELDS[kind]):
        raise ValueError(
            f"a {kind} event has the keys {sorted(EVENT_FIELDS[kind])}; got {sorted(event)}"
        )
    args = {k: v for k, v in event.items() if k != "kind"}
    when = args.pop("occurred_at")
    try:
        args["occurred_at"] = dt.datetime.fromisoformat(when)
    except (TypeError, ValueError):
        raise ValueError(f"event 'occurred_at' must be an ISO 8601 time; got {when!r}") from None
    if kind == "identify":
        return gallery.record_identification(args.pop("candidates"), **args)
    if kind == "failed_capture":
        if args.pop("decision") != "refused":
            raise ValueError(
                f"a failed_capture event's 'decision' must be 'refused'; got {event['decision']!r}"
            )
        return gallery.record_failed_capture(args.pop("reason"), **args)
    return gallery.record_verification(args.pop("subject_id"), args.pop("score"), **args)
