"""The booth as one object: a gallery, a rig, its calibration and models, and the services.

:class:`Booth` is built from plain values (a database URL, a rig name), so that the
command line, a REST service or a notebook drive the same code: reconstruct a walker,
enrol a subject, identify and verify walkers, identify a photo, train the models and
store a calibration. It prints nothing and parses no arguments.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from capture import DEFAULT_RIG_NAME, FrameSet, Rig, load_frameset, load_rig
from facebooth.booth import _services
from facebooth.booth._outbox import ResultNotStored, keep_result
from facebooth.booth._table_cache import use_cached_table
from facebooth.booth._walker import (
    CaptureRejected,
    PipelineOptions,
    check_enrolment_quality,
    reconstruct_walker,
    walker_quality,
)
from recognition import AlignedFace, CaptureQuality
from reconstruct import Calibration, Reconstruction


def open_gallery(db_url: str | None = None, *, create: bool = False, migrate: bool = False):
    """Open the gallery at ``db_url`` (a SQLite file or a SQLAlchemy URL).

    ``None`` means ``$FACEBOOTH_DB``, else ``./facebooth.sqlite``. ``create=True`` gives a
    new (empty) database the current schema. A database at an older schema is refused
    with a message to run ``facebooth db upgrade``, unless ``migrate=True`` and it is a
    writable SQLite file: then it is upgraded, with a
    :class:`gallery_db.SchemaUpgradedWarning` (see :func:`gallery_db.open_schema`).
    """
    from gallery_db import Gallery

    return Gallery(db_url, create=create, migrate=migrate)


@dataclass(frozen=True)
class BoothCapture:
    """One frame set through the booth's pipeline.

    Attributes
    ----------
    frameset : capture.FrameSet
    reconstruction : reconstruct.Reconstruction
        On the crop's grid.
    details : WalkerDetails
        What :func:`reconstruct_walker` reports besides the reconstruction.
    vector : ndarray of shape (d,) or None
        The descriptor of the active models (None when the booth has none loaded).
    aligned : recognition.AlignedFace or None
        The face on the canonical grid, when asked for.
    quality : recognition.CaptureQuality or None
        The capture's quality, with the aligned face.
    """

    frameset: FrameSet
    reconstruction: Reconstruction
    details: object
    vector: np.ndarray | None
    aligned: AlignedFace | None = None
    quality: CaptureQuality | None = None


@dataclass(frozen=True)
class Enrolment:
    """A subject's enrolment: the stored captures and the number of templates."""

    subject: str
    capture_ids: tuple
    n_templates: int

    def to_dict(self) -> dict:
        return {
            "subject": self.subject,
            "captures": list(self.capture_ids),
            "templates": self.n_templates,
        }


@dataclass(frozen=True)
class WalkerIdentification:
    """A walker identified: the 1:N search and what the capture pipeline reported."""

    path: str
    search: _services.SearchResult
    timings_s: dict
    crop_method: str
    quality: CaptureQuality | None = None

    def to_dict(self) -> dict:
        return {
            "frameset": self.path,
            "decision": self.search.decision,
            "threshold": self.search.threshold,
            "candidates": _candidates(self.search),
            "margin": self.search.margin,
            "model": self.search.model,
            "event_id": self.search.event_id,
            "timings_s": self.timings_s,
            "crop_method": self.crop_method,
            "quality": self.quality.to_dict() if self.quality is not None else None,
        }


def _candidates(found) -> list[dict]:
    fmr = found.estimated_fmr or (None,) * len(found.candidates)
    return [
        {"subject": c.subject, "score": c.score, "estimated_fmr": f}
        for c, f in zip(found.candidates, fmr, strict=True)
    ]


class Booth:
    """An open gallery with the booth's rig, its active calibration and the active models.

    Parameters
    ----------
    db_url : str, optional
        The gallery (see :func:`open_gallery`).
    rig : str or capture.Rig
        Rig name or rig file, or the rig itself.
    booth_id : str, optional
        Name of this booth, recorded in every event.
    need_models : bool
        Load the gallery's active descriptor, matcher and threshold, or the shipped
        model when the gallery has none of its own (training does not need them;
        enrolment and search do).
    threshold : float, optional
        Decide at this score instead of the models' stored threshold.
    threshold_fmr : float, optional
        Decide at the threshold the models' score calibration gives for this false-match
        rate (refused below what their non-mated comparisons support).
    create : bool
        Give a new database the current schema.
    migrate : bool
        Upgrade an older SQLite gallery's schema (see :func:`open_gallery`).
    options : PipelineOptions, optional
        Options of the capture pipeline (default: the booth's).
    """

    def __init__(
        self,
        db_url: str | None = None,
        *,
        rig: str | Rig = DEFAULT_RIG_NAME,
        booth_id: str | None = None,
        need_models: bool = True,
        create: bool = False,
        migrate: bool = False,
        options: PipelineOptions | None = None,
        threshold: float | None = None,
        threshold_fmr: float | None = None,
    ):
        if threshold is not None and threshold_fmr is not None:
            raise ValueError("give threshold or threshold_fmr, not both")
        self.gallery = open_gallery(db_url, create=create, migrate=migrate)
        try:
            self.rig = rig if isinstance(rig, Rig) else load_rig(rig)
            self.models = _services.load_models(self.gallery) if need_models else None
            if self.models is not None and threshold is not None:
                self.models = self.models.with_threshold(threshold)
            elif self.models is not None and threshold_fmr is not None:
                self.models = self.models.at_fmr(threshold_fmr)
        except BaseException:
            self.gallery.close()
            raise
        self.booth_id = booth_id
        self.options = options or PipelineOptions()
        self._calibration = None

    @property
    def calibration(self) -> tuple[Calibration, int]:
        """The rig's active calibration and its id (loaded once)."""
        if self._calibration is None:
            self._calibration = _services.load_calibration(self.gallery, self.rig.name)
            use_cached_table(self._calibration[0])  # a process per walker: not rebuilt each
        return self._calibration

    def close(self) -> None:
        self.gallery.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- the capture pipeline ------------------------------------------------------------
    def reconstruct(
        self, path, *, subject_id=None, align: bool = False, outbox=None
    ) -> BoothCapture:
        """Load and reconstruct one frame set; a refused capture is stored as an event.

        Parameters
        ----------
        path : path-like
            Frame-set folder.
        subject_id : str, optional
            The subject the capture is for (recorded with a failure when enrolled).
        align : bool
            Also return the aligned face (aligned once for it and the descriptor).
        outbox : path-like, optional
            Where the failed-capture event is kept when the gallery cannot store it (see
            :mod:`facebooth.booth._outbox`).

        Raises
        ------
        CaptureRejected
            After storing the failed-capture event, or keeping it in ``outbox`` (its
            ``kept`` attribute names the file) when the gallery is busy or unavailable.
        GalleryUnavailableError
            The gallery could not store the failed-capture event and no ``outbox`` was
            given (or writing to it failed; the error says so).
        ValueError, OSError
            The frame set cannot be read, or its images are not of the rig's size (checked
            from their headers, before decoding); no event is stored.
        """
        path = Path(path)
        frameset = load_frameset(path, rig=self.rig)
        if frameset.rig != self.rig.name:
            reason = (
                f"frame set comes from rig {frameset.rig!r}, this booth's rig is "
                f"{self.rig.name!r} (use --rig)"
            )
            rejected = CaptureRejected(reason, "calibration")
            rejected.kept = self._failed(reason, "calibration", frameset, path, subject_id, outbox)
            raise rejected
        calibration, _ = self.calibration
        try:
            recon, details = reconstruct_walker(frameset, calibration, self.rig, self.options)
            aligned = _services.align(recon) if align else None
            quality = walker_quality(recon, aligned) if aligned is not None else None
            vector = (
                _services.face_vector(recon, self.models, aligned=aligned)
                if self.models is not None
                else None
            )
        except CaptureRejected as exc:
            exc.kept = self._failed(exc.reason, exc.stage, frameset, path, subject_id, outbox)
            raise
        except ValueError as exc:  # alignment: "no face found" and the like
            rejected = CaptureRejected(str(exc), "align")
            rejected.kept = self._failed(str(exc), "align", frameset, path, subject_id, outbox)
            raise rejected from None
        return BoothCapture(frameset, recon, details, vector, aligned, quality)

    def _failed(self, reason, stage, frameset, path, subject_id, outbox=None) -> Path | None:
        """Store the failed-capture event; when the gallery fails, keep it in ``outbox``.

        Returns the outbox file that keeps it, or None when it was stored. The gallery
        links ``subject_id`` only when that subject is enrolled (no look-up here: it
        would fail first on a gallery that is down).

        Raises
        ------
        GalleryUnavailableError
            The gallery's busy or unavailable error, when there is no ``outbox`` or the
            event could not be written to it either (the message says why).
        """
        from gallery_db import GalleryUnavailableError

        event = _services.failed_capture_event(
            reason, stage, frameset, path, subject_id=subject_id or None, booth_id=self.booth_id
        )
        try:
            _services.store_event(self.gallery, event)
            return None
        except GalleryUnavailableError as exc:
            if outbox is None:
                raise
            result = {"frameset": str(path), "status": "refused", "stage": stage, "reason": reason}
            try:
                return keep_result(
                    outbox, event, result, gallery=self.gallery.describe(), reason=str(exc)
                )
            except OSError as keep_exc:
                raise type(exc)(
                    f"{exc}; the failed-capture event could not be kept in the outbox either: "
                    f"{type(keep_exc).__name__}: {keep_exc}"
                ) from exc

    # -- the services ----------------------------------------------------------------------
    def enrol(self, subject: str, paths, *, name=None, sessions=None, add=False) -> Enrolment:
        """Enrol one subject from frame-set folders, in one transaction.

        Each capture gets the active descriptor's template and a cone template (for
        :meth:`identify_image`). A frame set the pipeline refuses, or whose capture quality
        is below the gate (:func:`~facebooth.booth._walker.check_enrolment_quality`),
        refuses the whole enrolment (its failure is stored as an event; nothing is
        enrolled).

        Raises
        ------
        CaptureRejected
            When a frame set cannot be reconstructed or its quality is too low.
        ValueError
            When the subject is enrolled already and ``add`` is not set.
        """
        from facebooth.booth._cones import cone_template_data

        _, calibration_id = self.calibration
        if not add and self.gallery.has_subject(subject):
            raise ValueError(f"subject {subject!r} is already enrolled (use --add to add captures)")
        captures = []
        for i, path in enumerate(paths):
            capture = self.reconstruct(path, subject_id=subject, align=True)
            try:
                check_enrolment_quality(capture.quality)
            except CaptureRejected as exc:
                self._failed(exc.reason, exc.stage, capture.frameset, path, subject)
                raise
            captures.append(
                _services.capture_data(
                    capture.frameset,
                    capture.reconstruction,
                    capture.vector,
                    self.models,
                    calibration_id=calibration_id,
                    session=sessions[i] if sessions else None,
                    booth_id=self.booth_id,
                    source_path=path,
                    extra_templates=(cone_template_data(capture.aligned),),
                )
            )
        if add:
            result = self.gallery.add_captures(subject, captures)
        else:
            result = self.gallery.enroll(subject, captures, name=name)
        return Enrolment(subject, tuple(result.capture_ids), len(result.template_ids))

    def identify(self, path, *, top_k: int = 5, outbox=None) -> WalkerIdentification:
        """1:N search of one walker's frame set; the identify event is stored.

        Parameters
        ----------
        path : path-like
            Frame-set folder.
        top_k : int
            Candidates to return.
        outbox : path-like, optional
            Where the result is kept when the gallery cannot store its event (see
            :mod:`facebooth.booth._outbox`).

        Raises
        ------
        CaptureRejected
            The pipeline refused the frame set (its failed-capture event is stored, or
            kept in ``outbox``: see :meth:`reconstruct`).
        ResultNotStored
            The gallery could not store the event; the exception carries the result and
            the outbox file that keeps it.
        """
        capture = self.reconstruct(path, align=True, outbox=outbox)
        found, event = self._identify_event(capture, top_k)
        result = WalkerIdentification(
            str(path),
            found,
            capture.reconstruction.timings,
            capture.details.crop.method,
            capture.quality,
        )
        event_id = self._store_event(event, result.to_dict(), outbox)
        return replace(result, search=replace(found, event_id=event_id))

    def search(self, capture: BoothCapture, *, top_k: int = 5, outbox=None):
        """1:N search of a reconstructed capture; the identify event is stored.

        Returns a :class:`~facebooth.booth._services.SearchResult`; ``outbox`` and the
        errors are those of :meth:`identify`.
        """
        found, event = self._identify_event(capture, top_k)
        payload = {
            "decision": found.decision,
            "threshold": found.threshold,
            "candidates": _candidates(found),
            "margin": found.margin,
            "model": found.model,
            "event_id": None,
        }
        return replace(found, event_id=self._store_event(event, payload, outbox))

    def _identify_event(self, capture: BoothCapture, top_k: int):
        return _services.identify_event(
            self.gallery,
            capture.frameset,
            capture.vector,
            self.models,
            top_k=top_k,
            booth_id=self.booth_id,
        )

    def verify(self, subject: str, path, *, outbox=None) -> dict:
        """1:1 check of a claimed identity with one frame set; the verify event is stored.

        ``outbox`` and the errors are those of :meth:`identify`.
        """
        self.gallery.subject(subject)  # unknown subject: a clear error before any work
        capture = self.reconstruct(path, subject_id=subject, outbox=outbox)
        result, event = _services.verify_event(
            self.gallery,
            subject,
            capture.frameset,
            capture.vector,
            self.models,
            booth_id=self.booth_id,
        )
        result["event_id"] = self._store_event(event, result, outbox)
        return result

    def _store_event(self, event: dict, payload: dict, outbox) -> int:
        """Store an identify or verify event; when the gallery fails, keep it in ``outbox``.

        Raises
        ------
        ResultNotStored
            From the gallery's busy or unavailable error, with ``payload`` and the file.
        """
        from gallery_db import GalleryUnavailableError

        try:
            return _services.store_event(self.gallery, event)
        except GalleryUnavailableError as exc:
            kept = keep_error = None
            if outbox is not None:
                try:
                    kept = keep_result(
                        outbox,
                        event,
                        payload,
                        gallery=self.gallery.describe(),
                        reason=str(exc),
                    )
                except OSError as keep_exc:
                    keep_error = f"{type(keep_exc).__name__}: {keep_exc}"
            raise ResultNotStored(exc, payload, kept, keep_error) from exc

    def identify_image(self, image, *, top_k: int = 5, scale_from_rig=True, method="subspace"):
        """Identify one grey photo by the gallery's cone templates (see
        :func:`facebooth.booth._cones.identify_image`); the event is stored.

        ``scale_from_rig`` starts the pose search at the rig's scale at its nominal
        distance; otherwise at the size of the detected face box.
        """
        from facebooth.booth._cones import identify_image

        return identify_image(
            self.gallery,
            image,
            top_k=top_k,
            px_per_mm=1.0 / self.rig.mm_per_pixel() if scale_from_rig else None,
            method=method,
            booth_id=self.booth_id,
            rig=self.rig.name,
        )

    def train(
        self,
        entries,
        *,
        matcher="within_scatter",
        target_fmr=1e-3,
        holdout=0.3,
        seed=0,
        progress=None,
    ):
        """Train and store the descriptor, the matcher and the threshold.

        Parameters
        ----------
        entries : sequence of capture.ManifestEntry
            The training population (people captured at least twice).
        progress : callable, optional
            Wraps the entries' iteration (e.g. a progress bar).

        Returns
        -------
        models : BoothModels
            As stored, with their ids.
        labels : list of str
            The person of each capture trained on.
        refused : list of dict
            ``path`` and ``reason`` of each frame set the pipeline refused.

        Raises
        ------
        ValueError
            The population is too small for the descriptor or for ``target_fmr``
            (checked on ``entries`` before any reconstruction, and again on the captures
            the pipeline accepted).
        """
        entries = list(entries)
        # before any reconstruction: people, sessions and the threshold's support
        _services.check_training_plan(
            [e.subject for e in entries], holdout=holdout, target_fmr=target_fmr, seed=seed
        )
        faces, labels, refused = [], [], []
        for e in progress(entries) if progress is not None else entries:
            try:
                faces.append(_services.align(self.reconstruct(e.path).reconstruction))
                labels.append(e.subject)
            except CaptureRejected as exc:
                refused.append({"path": str(e.path), "reason": str(exc)})
        models = _services.train_models(
            faces, labels, matcher=matcher, target_fmr=target_fmr, holdout=holdout, seed=seed
        )
        return _services.store_models(self.gallery, models), labels, refused

    def store_calibration(self, calibration: Calibration) -> int:
        """Store a calibration as its rig's active one; its id."""
        return _services.store_calibration(self.gallery, calibration)
