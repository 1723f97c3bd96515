"""The shapes of the API's answers (pydantic), so that ``/openapi.json`` describes them."""

from __future__ import annotations

import datetime as dt

from pydantic import BaseModel, ConfigDict


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Health(BaseModel):
    status: str
    booth: str
    gallery: str
    schema_revision: str
    executor: str
    workers: int
    queue_depth: int


class Candidate(BaseModel):
    subject: str
    score: float
    rank: int


class Identification(BaseModel):
    decision: str
    threshold: float
    estimated_fmr: float | None
    candidates: list[Candidate]
    event_id: int | None
    quality: dict
    timings_s: dict[str, float]
    crop_method: str


class EnrolledCapture(BaseModel):
    id: int
    quality: dict
    timings_s: dict[str, float]


class Enrolment(BaseModel):
    subject: str
    captures: list[EnrolledCapture]
    templates: int


class Verification(_Open):
    subject: str
    score: float
    decision: str
    threshold: float
    event_id: int | None


class ImageCandidate(BaseModel):
    subject: str
    distance: float
    similarity: float


class ImageIdentification(BaseModel):
    decision: str
    distance_threshold: float
    threshold_source: str
    template_version: str
    candidates: list[ImageCandidate]
    event_id: int | None


class Subject(BaseModel):
    subject_id: str
    name: str | None
    consent_at: dt.datetime
    created_at: dt.datetime
    n_captures: int
    n_templates: int


class SubjectPage(BaseModel):
    total: int
    offset: int
    limit: int
    subjects: list[Subject]


class Capture(BaseModel):
    id: int
    session: str | None
    booth_id: str | None
    rig: str
    captured_at: dt.datetime
    quality: dict
    templates: list[str]
    renderings: list[str]


class SubjectDetail(BaseModel):
    subject: Subject
    captures: list[Capture]


class Erasure(_Open):
    subject_id: str
    captures: int
    templates: int
    pending: list[str]


class EventCandidate(BaseModel):
    rank: int
    subject: str
    score: float


class Event(BaseModel):
    id: int
    kind: str
    occurred_at: dt.datetime
    decision: str
    booth_id: str | None
    rig: str | None
    threshold: float | None
    score: float | None
    subject_id: str | None
    stage: str | None
    reason: str | None
    candidates: list[EventCandidate]


class EventPage(BaseModel):
    offset: int
    limit: int
    events: list[Event]


class AuditRow(BaseModel):
    id: int
    occurred_at: dt.datetime
    key_id: str | None
    subject_id: str | None
    capture_id: int | None
    what: str


class AuditPage(BaseModel):
    offset: int
    limit: int
    entries: list[AuditRow]
