"""Identify, verify and failed-capture events with their ranked candidates.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`).
"""

from __future__ import annotations

import datetime as dt
import json
import numbers
from collections.abc import Iterable

import sqlalchemy as sa
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from _checks import check_option
from gallery_db import _keys
from gallery_db._errors import NotFoundError
from gallery_db._models import DataKey, Event, EventCandidate, Subject
from gallery_db._records import EventRecord, check_name, check_score, check_text, check_time
from gallery_db._store import Store, check_subject_id, now

EVENT_KINDS = ("identify", "verify", "failed_capture")
IDENTIFY_DECISIONS = ("known", "unknown")
VERIFY_DECISIONS = ("accept", "reject")

# ``event.sealed_under``: whose data key sealed a failed capture's reason and source path.
SEALED_UNDER_SUBJECT = "subject"
SEALED_UNDER_EVENTS = _keys.EVENTS_PURPOSE
SEALED_ERASED = "erased"  # the subject's data key was destroyed (see delete_subject)


class Events(Store):
    """Record and read identify, verify and failed-capture events."""

    def _add_event(self, s: Session, **values) -> Event:
        event = Event(**values)
        s.add(event)
        s.flush()
        return event

    def record_identification(
        self,
        candidates: Iterable,
        *,
        decision: str,
        threshold: float | None,
        capture_hash: str | None = None,
        booth_id: str | None = None,
        rig: str | None = None,
        template_kind: str | None = None,
        template_version: str | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store an identify event: the ranked candidates, the decision and the threshold.

        Parameters
        ----------
        candidates : iterable of (subject_id, score) or of recognition.Candidate
            Best first (rank 1); every subject must be enrolled. The ranks stored are
            the positions in this order.
        decision : {"known", "unknown"}
            The outcome at ``threshold``.
        threshold : float or None
            The threshold the decision used.
        capture_hash : str, optional
            Content hash of the probe frame set.

        Returns
        -------
        int
            The event's id.
        """
        check_option("decision", decision, IDENTIFY_DECISIONS)
        threshold = check_score("threshold", threshold, optional=True)
        pairs = _candidate_pairs(candidates)
        common = self._event_common(capture_hash, booth_id, rig, template_kind, template_version)
        occurred_at = check_time("occurred_at", occurred_at) or now()

        def work(s: Session) -> int:
            ids = self._subject_ids(s, [sid for sid, _ in pairs], lock=True)
            event = self._add_event(
                s,
                kind="identify",
                occurred_at=occurred_at,
                decision=decision,
                threshold=threshold,
                **common,
            )
            for rank, (sid, score) in enumerate(pairs, start=1):
                s.add(
                    EventCandidate(event_id=event.id, rank=rank, subject_id=ids[sid], score=score)
                )
            return event.id

        return self._write("recording an identification", work)

    def record_verification(
        self,
        subject_id: str,
        score: float,
        *,
        decision: str,
        threshold: float | None,
        capture_hash: str | None = None,
        booth_id: str | None = None,
        rig: str | None = None,
        template_kind: str | None = None,
        template_version: str | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store a verify event: the claimed subject, the score and the decision.

        ``decision`` is ``"accept"`` or ``"reject"``; the claimed subject must be enrolled.
        """
        check_subject_id(subject_id)
        score = check_score("score", score)
        check_option("decision", decision, VERIFY_DECISIONS)
        threshold = check_score("threshold", threshold, optional=True)
        common = self._event_common(capture_hash, booth_id, rig, template_kind, template_version)
        occurred_at = check_time("occurred_at", occurred_at) or now()

        def work(s: Session) -> int:
            subj = self._subject_row(s, subject_id, lock=True)
            return self._add_event(
                s,
                kind="verify",
                occurred_at=occurred_at,
                decision=decision,
                threshold=threshold,
                score=score,
                subject_id=subj.id,
                **common,
            ).id

        return self._write("recording a verification", work)

    def record_failed_capture(
        self,
        reason: str,
        *,
        stage: str | None = None,
        capture_hash: str | None = None,
        source_path: str | None = None,
        booth_id: str | None = None,
        rig: str | None = None,
        subject_id: str | None = None,
        occurred_at: dt.datetime | None = None,
    ) -> int:
        """Store a failed-capture event: a frame set refused, with its reason.

        Parameters
        ----------
        reason : str
            Why it was refused (one line, e.g. "too dark: median 0.8% of full scale").
        stage : str, optional
            Where it failed, e.g. ``"ambient"``, ``"face"``, ``"calibration"``.
        subject_id : str, optional
            The subject it was meant for. Linked only when that subject is enrolled; the id
            of a person who is not enrolled is not stored.

        ``reason`` and ``source_path`` (a path often names the person) are stored sealed:
        under the linked subject's data key, so that erasing the subject shreds them with
        its templates, else under the gallery's events key. Needs the master key.
        """
        check_text("reason", reason, max_len=4000)
        check_name("stage", stage, max_len=32) if stage is not None else None
        common = self._event_common(capture_hash, booth_id, rig, None, None)
        if subject_id is not None:
            check_subject_id(subject_id)
        occurred_at = check_time("occurred_at", occurred_at) or now()
        path = None if source_path is None else str(source_path)

        def work(s: Session) -> int:
            link = None
            if subject_id is not None:
                link = s.scalar(
                    select(Subject.id)
                    .where(Subject.external_id == subject_id)
                    .with_for_update(read=True)
                )
            # Inserted without its reason and path, sealed once the row has its id (the
            # associated data binds the ciphertext to the row): no plaintext is written.
            event = self._add_event(
                s,
                kind="failed_capture",
                occurred_at=occurred_at,
                decision="refused",
                stage=stage,
                subject_id=link,
                **common,
            )
            if link is not None:
                key, owner, under = self._subject_key(s, link), link, SEALED_UNDER_SUBJECT
            else:
                key, owner, under = self._events_key(s), SEALED_UNDER_EVENTS, SEALED_UNDER_EVENTS
            plain = {"reason": reason, "source_path": path}
            event.sealed = _keys.seal(
                key, json.dumps(plain).encode(), _keys.event_aad(self.gallery_id, owner, event.id)
            )
            event.sealed_under = under
            return event.id

        return self._write("recording a failed capture", work)

    @staticmethod
    def _event_common(capture_hash, booth_id, rig, template_kind, template_version) -> dict:
        check_text("capture_hash", capture_hash, max_len=128, optional=True)
        check_text("booth_id", booth_id, max_len=64, optional=True)
        if rig is not None:
            check_name("rig", rig)
        if template_kind is not None:
            check_name("template_kind", template_kind, max_len=32)
        if template_version is not None:
            check_name("template_version", template_version)
        return {
            "capture_hash": capture_hash,
            "booth_id": booth_id,
            "rig": rig,
            "template_kind": template_kind,
            "template_version": template_version,
        }

    def _events_key(self, s: Session) -> bytes:
        """The gallery's events key (seals unlinked failed captures), unwrapped."""
        row = s.scalars(
            select(DataKey).where(
                DataKey.purpose == _keys.EVENTS_PURPOSE, DataKey.subject_id.is_(None)
            )
        ).one()
        return self._unwrap(row.wrapped, row.master_key_id, _keys.EVENTS_PURPOSE, None)

    def _opened(self, s: Session, events) -> dict[int, dict]:
        """``{event id: {"reason", "source_path"}}`` of the events with sealed fields.

        One query for the linked subjects' data keys, one for the events key, each only
        when needed; events without sealed fields need no master key.
        """
        sealed = [
            e
            for e in events
            if e.sealed is not None
            and e.sealed_under in (SEALED_UNDER_SUBJECT, SEALED_UNDER_EVENTS)
        ]
        if not sealed:
            return {}
        linked = [e for e in sealed if e.sealed_under == SEALED_UNDER_SUBJECT]
        keys = self._subject_keys(s, {e.subject_id for e in linked})
        if len(linked) < len(sealed):
            keys[SEALED_UNDER_EVENTS] = self._events_key(s)
        out = {}
        for e in sealed:
            owner = e.subject_id if e.sealed_under == SEALED_UNDER_SUBJECT else SEALED_UNDER_EVENTS
            plain = _keys.unseal(
                keys[owner],
                e.sealed,
                _keys.event_aad(self.gallery_id, owner, e.id),
                f"gallery {self.describe()}: the reason and source path of event {e.id}",
            )
            out[e.id] = json.loads(plain)
        return out

    def _event_records(self, s: Session, events) -> list[EventRecord]:
        from recognition import Candidate  # see _candidate_pairs

        opened = self._opened(s, events)
        subject_ids = {e.subject_id for e in events if e.subject_id is not None}
        for e in events:
            subject_ids.update(c.subject_id for c in e.candidates)
        names = {}
        if subject_ids:
            names = dict(
                s.execute(
                    select(Subject.id, Subject.external_id).where(Subject.id.in_(subject_ids))
                ).all()
            )
        return [
            EventRecord(
                id=e.id,
                kind=e.kind,
                occurred_at=e.occurred_at,
                decision=e.decision,
                booth_id=e.booth_id,
                rig=e.rig,
                template_kind=e.template_kind,
                template_version=e.template_version,
                threshold=e.threshold,
                score=e.score,
                capture_hash=e.capture_hash,
                subject_id=None if e.subject_id is None else names[e.subject_id],
                stage=e.stage,
                reason=opened.get(e.id, {}).get("reason", e.reason),
                source_path=opened.get(e.id, {}).get("source_path", e.source_path),
                candidates=tuple(
                    Candidate(subject=names[c.subject_id], score=c.score, rank=c.rank)
                    for c in e.candidates
                ),
                erased=e.sealed_under == SEALED_ERASED,
            )
            for e in events
        ]

    def event(self, event_id: int) -> EventRecord:
        """One stored event; :class:`NotFoundError` when there is none."""
        with self._read("reading an event") as s:
            e = s.get(Event, event_id)
            if e is None:
                raise NotFoundError(f"no event {event_id} in the gallery")
            return self._event_records(s, [e])[0]

    def events(
        self,
        *,
        kind: str | Iterable[str] | None = None,
        subject_id: str | None = None,
        capture_hash: str | None = None,
        since: dt.datetime | None = None,
        limit: int | None = 100,
    ) -> list[EventRecord]:
        """Stored events, newest first.

        Parameters
        ----------
        kind : {"identify", "verify", "failed_capture"} or a sequence of them, optional
            Only events of this kind (of these kinds).
        subject_id : str, optional
            Only events naming this subject (claimed, or among the candidates).
        capture_hash : str, optional
            Only events of the probe frame set with this content hash (an indexed
            look-up: finding one frame set's events costs the same in any gallery size).
        since : datetime, optional
            Only events that occurred at or after this (timezone-aware) time.
        limit : int or None
            At most this many, >= 1 (None: all).

        The events come in one query, with their candidates (one more) and the names and
        data keys they need (one each, when needed).
        """
        kinds, capture_hash, since, limit = _event_filters(kind, capture_hash, since, limit)
        if subject_id is not None:
            check_subject_id(subject_id)
        query = (
            select(Event)
            .options(selectinload(Event.candidates))
            .order_by(Event.occurred_at.desc(), Event.id.desc())
        )
        if kinds is not None:
            query = query.where(Event.kind.in_(kinds))
        if capture_hash is not None:
            query = query.where(Event.capture_hash == capture_hash)
        if since is not None:
            query = query.where(Event.occurred_at >= since)
        if limit is not None:
            query = query.limit(limit)
        with self._read("listing events") as s:
            if subject_id is not None:
                subj = self._subject_row(s, subject_id)
                named = select(EventCandidate.event_id).where(EventCandidate.subject_id == subj.id)
                query = query.where(sa.or_(Event.subject_id == subj.id, Event.id.in_(named)))
            return self._event_records(s, list(s.scalars(query)))


def _event_filters(kind, capture_hash, since, limit):
    """The checked filters of :meth:`Events.events`: ``(kinds, capture_hash, since, limit)``."""
    kinds = None
    if kind is not None:
        kinds = (kind,) if isinstance(kind, str) else tuple(kind) if _is_sequence(kind) else None
        if not kinds:
            raise ValueError(
                f"kind must be one of {', '.join(map(repr, EVENT_KINDS))} or a non-empty "
                f"sequence of them; got {kind!r}"
            )
        for k in kinds:
            check_option("kind", k, EVENT_KINDS)
    check_text("capture_hash", capture_hash, max_len=128, optional=True)
    since = check_time("since", since)
    if limit is not None and (
        isinstance(limit, bool) or not isinstance(limit, numbers.Integral) or limit < 1
    ):
        raise ValueError(f"limit must be an int >= 1 or None; got {limit!r}")
    return kinds, capture_hash, since, None if limit is None else int(limit)


def _is_sequence(value) -> bool:
    return isinstance(value, list | tuple | set | frozenset)


def _candidate_pairs(candidates) -> list[tuple[str, float]]:
    """``(subject_id, score)`` of each candidate, checked."""
    # recognition pulls in scikit-learn and SciPy: imported when events are written or
    # read, so that opening a gallery (``facebooth db``, ``gallery list``) stays quick.
    from recognition import Candidate

    pairs = []
    for item in candidates:
        if isinstance(item, Candidate):
            sid, score = item.subject, item.score
        else:
            try:
                sid, score = item
            except (TypeError, ValueError) as exc:
                raise ValueError(
                    f"candidates must hold (subject_id, score) pairs; got {item!r}"
                ) from exc
        pairs.append((check_subject_id(sid), check_score("candidate score", score)))
    return pairs
