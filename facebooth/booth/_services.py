"""The booth's recognition side: calibrations and models in the gallery, templates,
enrolment, identification and verification.

Everything here goes through :class:`gallery_db.Gallery`; the array work is done by
:mod:`recognition` and :mod:`facebooth.booth._walker`.
"""

from __future__ import annotations

import datetime as dt
import hashlib
from dataclasses import dataclass, replace

import numpy as np

from capture import FrameSet
from facebooth._command import jsonable
from facebooth.booth._calibration_io import check_figures
from gallery_db import CaptureData, Gallery, NotFoundError, TemplateData
from recognition import (
    CosineMatcher,
    EuclideanMatcher,
    Identification,
    NormalMapDescriptor,
    ThresholdSupport,
    WithinScatterMatcher,
    align_face,
    bootstrap_threshold,
    nonmated_pairs,
    smallest_supported_fmr,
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
MIN_TRAIN_PEOPLE = 10
"""A site population smaller than this cannot give a descriptor of its own: the shipped one
is better (it learned from a thousand people)."""
MIN_TRAIN_SESSIONS = 2


@dataclass
class BoothModels:
    """The trained descriptor, the matcher, the decision threshold and what it rests on.

    ``source`` is ``"site"`` for models trained on the gallery's own population
    (``facebooth train``), ``"shipped"`` for the model packaged with facebooth, used when
    the gallery has none of its own. ``support`` (where known) holds the number of
    non-mated comparisons behind the threshold, its bootstrap interval and the score
    calibration that turns a score into an estimated false-match rate.
    """

    descriptor: NormalMapDescriptor
    matcher: object
    matcher_name: str
    threshold: float
    target_fmr: float
    descriptor_id: int | None = None
    matcher_id: int | None = None
    support: ThresholdSupport | None = None
    source: str = "site"
    shipped_name: str | None = None

    @property
    def template_version(self) -> str:
        """Templates are valid for this trained descriptor only (code version and model id)."""
        code = self.descriptor.version.replace("/", ":")
        if self.source == "shipped":
            return f"{code}+{self.shipped_name}"
        return f"{code}+m{self.descriptor_id}" if self.descriptor_id is not None else code

    def estimated_fmr(self, score: float) -> float | None:
        """The estimated false-match rate of a threshold at ``score`` (None if unknown).

        Never below ``support.smallest_supported_fmr`` (3 / the non-mated comparisons):
        a lower figure would be the tail model's extrapolation, which the comparisons
        cannot back; at that floor the rate is only known to be at most that.
        """
        if self.support is None:
            return None
        fmr = float(self.support.calibration.fmr(float(score)))
        return max(fmr, float(self.support.smallest_supported_fmr))

    def at_fmr(self, fmr: float) -> BoothModels:
        """These models with the threshold for ``fmr`` from their score calibration.

        Raises ValueError when the models carry no calibration or ``fmr`` is below what
        their non-mated comparisons support.
        """
        if self.support is None:
            raise ValueError(
                "these models carry no score calibration: give an explicit --threshold, or "
                "retrain them (facebooth train)"
            )
        threshold = self.support.calibration.threshold_at(fmr)
        return replace(self, threshold=float(threshold), target_fmr=float(fmr))

    def with_threshold(self, threshold: float) -> BoothModels:
        """These models deciding at an explicit ``threshold``."""
        t = float(threshold)
        if not np.isfinite(t):
            raise ValueError(f"threshold must be finite; got {threshold!r}")
        fmr = self.estimated_fmr(t)
        return replace(self, threshold=t, target_fmr=float("nan") if fmr is None else fmr)


def align(reconstruction: Reconstruction):
    """The reconstruction on the canonical face grid."""
    return align_face(
        reconstruction.height,
        reconstruction.normals,
        reconstruction.mask,
        reconstruction.mm_per_pixel,
        reconstruction.albedo,
    )


def holdout_people(people, holdout: float, seed: int) -> set:
    """The people held out for the threshold: ``holdout`` of them (at least 2), by ``seed``."""
    people = np.asarray(people)
    n_hold = int(round(holdout * people.size)) if holdout > 0 else 0
    n_hold = min(max(n_hold, 2 if holdout > 0 else 0), people.size - 2)
    rng = np.random.default_rng(seed)
    return set(rng.choice(people, size=n_hold, replace=False).tolist()) if n_hold else set()


def check_training_plan(labels, *, holdout: float, target_fmr: float, seed: int = 0) -> int:
    """Refuse, before any reconstruction, a population too small for what training must do.

    The population needs ``MIN_TRAIN_PEOPLE`` people with ``MIN_TRAIN_SESSIONS`` captures
    each, and its held-out people must give enough non-mated comparisons for
    ``target_fmr``: at least ``3 / target_fmr`` (the rule of three).

    Parameters
    ----------
    labels : array_like of shape (n,)
        The person of each capture.

    Returns
    -------
    int
        The number of non-mated comparisons the held-out captures will give.
    """
    labels = np.asarray([str(v) for v in labels])
    people = check_population(labels)
    held = holdout_people(people, holdout, seed)
    counts = np.array([int(np.sum(labels == p)) for p in sorted(held)])
    n = int(counts.sum())
    n_nonmated = (n * (n - 1) - int(np.sum(counts * (counts - 1)))) // 2
    floor = smallest_supported_fmr(n_nonmated)
    if target_fmr < floor:
        need = int(np.ceil(3.0 / target_fmr))
        raise ValueError(
            f"target_fmr {target_fmr:g} needs at least {need} non-mated comparisons among the "
            f"held-out people; {len(held)} held-out people ({n} captures) give {n_nonmated} "
            f"(smallest supported FMR {floor:.2g}): capture more people, or raise --target-fmr"
        )
    return n_nonmated


def train_models(
    aligned_faces,
    labels,
    *,
    matcher: str = "within_scatter",
    target_fmr: float = 1e-3,
    holdout: float = 0.3,
    seed: int = 0,
    n_boot: int = 200,
    require_support: bool = True,
) -> BoothModels:
    """Learn the descriptor and the matcher from a training population; set the threshold.

    The people are split: the descriptor and matcher learn from ``1 - holdout`` of them,
    the threshold for ``target_fmr`` is measured on the held-out people's mated and
    non-mated comparisons (scores on the training people themselves would be optimistic),
    with a bootstrap interval over people and a score calibration
    (:func:`recognition.bootstrap_threshold`).

    Parameters
    ----------
    aligned_faces : sequence of AlignedFace
    labels : array_like of shape (n,)
        Person of each face; each person needs at least two captures.
    require_support : bool
        When the held-out comparisons cannot support ``target_fmr`` (fewer than
        ``3 / target_fmr``), raise ValueError (the default). With False (research code
        that measures its own operating points), the threshold is the empirical one and
        ``support`` is None.
    """
    if matcher not in MATCHERS:
        raise ValueError(f"matcher must be one of {sorted(MATCHERS)}; got {matcher!r}")
    labels = np.asarray([str(v) for v in labels])
    if require_support:  # refuse before the work what the held-out people cannot support
        check_training_plan(labels, holdout=holdout, target_fmr=target_fmr, seed=seed)
    people = check_population(labels, minimum=4 if not require_support else MIN_TRAIN_PEOPLE)
    held = holdout_people(people, holdout, seed)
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
    threshold, support = _threshold(
        m.score(X_hold, X_hold), y_hold, target_fmr, n_boot, seed, require_support
    )
    return BoothModels(descriptor, m, matcher, threshold, float(target_fmr), support=support)


def _threshold(scores, labels, target_fmr, n_boot, seed, require_support):
    """``(threshold, support)`` for ``target_fmr`` on held-out all-against-all ``scores``.

    ``support`` is None where the comparisons cannot support the target and
    ``require_support`` is False (the threshold is then the empirical one).
    """
    mated, nonmated = nonmated_pairs(scores, labels)
    supported = nonmated.size and target_fmr >= smallest_supported_fmr(nonmated.size)
    if supported or require_support:
        # unsupported, this raises with the figures of what is missing
        support = bootstrap_threshold(scores, labels, target_fmr, n_boot=n_boot, seed=seed)
        return support.threshold, support
    return float(threshold_at_fmr(mated, nonmated, target_fmr).threshold), None


def check_population(labels, *, minimum: int = MIN_TRAIN_PEOPLE) -> np.ndarray:
    """The people of a training population; ValueError unless it is large enough.

    Training needs at least ``minimum`` people (default ``MIN_TRAIN_PEOPLE``) captured at
    least ``MIN_TRAIN_SESSIONS`` times each (the descriptor and the matcher learn from
    some, the threshold is measured on the others).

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
    few = int(np.sum(counts < MIN_TRAIN_SESSIONS))
    if people.size < minimum or few:
        raise ValueError(
            f"training needs at least {minimum} people captured at least "
            f"{MIN_TRAIN_SESSIONS} times each; got {people.size} people, {few} captured fewer "
            f"times (below that, keep the shipped model)"
        )
    return people


def _make_matcher(name: str, descriptor: NormalMapDescriptor):
    if name == "within_scatter":
        return WithinScatterMatcher(groups=descriptor.feature_groups_)
    return MATCHERS[name]()


def store_models(gallery: Gallery, models: BoothModels) -> BoothModels:
    """Store the models as the gallery's active ones, and the threshold with them."""
    if models.source != "site":
        raise ValueError("only site-trained models are stored in a gallery")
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
        TEMPLATE_KIND,
        models.template_version,
        models.threshold,
        target_fmr=models.target_fmr,
        support=None if models.support is None else jsonable(models.support.to_dict()),
    )
    gallery.set_descriptor_version(TEMPLATE_KIND, models.template_version)
    return models


def load_models(gallery: Gallery, *, shipped: bool = True) -> BoothModels:
    """The gallery's active descriptor, matcher and threshold; else the shipped model.

    With ``shipped`` False, a gallery without models of its own raises NotFoundError.
    """
    try:
        d = gallery.active_model("descriptor")
    except NotFoundError:
        if not shipped:
            raise
        from facebooth.booth._shipped import load_shipped_models

        return load_shipped_models()
    m = gallery.active_model("matcher")
    descriptor = NormalMapDescriptor.from_state(d.state())
    cls = MATCHERS.get(m.name)
    if cls is None:
        raise ValueError(f"the gallery's matcher model {m.name!r} is unknown to this facebooth")
    mstate = {"kind": m.version, "params": m.meta.get("params", {}), "arrays": dict(m.arrays)}
    matcher = cls.from_state(mstate)
    version = f"{descriptor.version.replace('/', ':')}+m{d.id}"
    thr = gallery.threshold(TEMPLATE_KIND, version)
    support = None if thr.support is None else ThresholdSupport.from_dict(thr.support)
    return BoothModels(
        descriptor,
        matcher,
        m.name,
        float(thr.value),
        float(thr.target_fmr or 0.0),
        d.id,
        m.id,
        support,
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

    ``candidates`` is a tuple of :class:`recognition.Candidate` (subject, score, rank);
    ``estimated_fmr`` the estimated false-match rate of a threshold at each candidate's
    score (None without a score calibration); ``model`` which models decided (their
    template version, ``site`` or ``shipped``).
    """

    candidates: tuple
    decision: str
    threshold: float
    event_id: int | None
    estimated_fmr: tuple | None = None
    model: dict | None = None

    @property
    def margin(self) -> float | None:
        """Distance of the best score from the threshold (positive: above it)."""
        return None if not self.candidates else float(self.candidates[0].score - self.threshold)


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
    fmr = (
        None
        if models.support is None
        else tuple(models.estimated_fmr(c.score) for c in found.candidates)
    )
    result = SearchResult(
        found.candidates, decision, models.threshold, None, fmr, model_info(models)
    )
    return result, event


def model_info(models: BoothModels) -> dict:
    """Which models decide: source, template version, target FMR (JSON's types)."""
    return {
        "source": models.source,
        "template_version": models.template_version,
        "target_fmr": models.target_fmr,
    }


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
        "margin": score - models.threshold,
        "estimated_fmr": models.estimated_fmr(score),
        "model": model_info(models),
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
