"""The watcher's resume finds a frame set's stored event with one indexed query."""

from __future__ import annotations

import datetime as dt
import re

import sqlalchemy as sa

from facebooth.booth._inbox import _stored_event
from gallery_db import Gallery
from gallery_db._models import Event

TARGET = "ab" * 32
STARTED = dt.datetime(2026, 12, 24, 9, 0, tzinfo=dt.UTC)
N_NEWER = 2000


def _statements(g):
    seen = []
    sa.event.listen(
        g.engine,
        "before_cursor_execute",
        lambda c, cur, sql, params, *a: seen.append((sql, params)),
    )
    return seen


def _reads_events(sql: str) -> bool:
    return re.search(r"\bFROM event\b", sql) is not None


def test_resume_is_one_indexed_query_among_many_newer_events(tmp_path):
    with Gallery(tmp_path / "g.sqlite", create=True) as g:
        # an earlier attempt of the same frame set (before this attempt started): not it
        g.record_identification(
            [],
            decision="unknown",
            threshold=0.5,
            capture_hash=TARGET,
            occurred_at=STARTED - dt.timedelta(hours=1),
        )
        target = g.record_identification(
            [],
            decision="unknown",
            threshold=0.5,
            capture_hash=TARGET,
            occurred_at=STARTED + dt.timedelta(seconds=1),
        )
        with g.engine.begin() as c:  # other walkers' events, all newer than the target
            c.execute(
                sa.insert(Event.__table__),
                [
                    {
                        "kind": ("identify", "failed_capture", "verify")[i % 3],
                        "occurred_at": STARTED + dt.timedelta(seconds=2 + i),
                        "decision": "unknown",
                        "capture_hash": f"{i:064x}",
                    }
                    for i in range(N_NEWER)
                ],
            )
        seen = _statements(g)
        found = _stored_event(g, TARGET, STARTED)
        assert found is not None and found.id == target and found.kind == "identify"
        on_events = [(sql, p) for sql, p in seen if _reads_events(sql)]
        assert len(on_events) == 1, [sql for sql, _ in seen]
        selects = [sql for sql, _ in seen if sql.lstrip().upper().startswith("SELECT")]
        assert len(selects) <= 2, selects  # the event and its candidates: no page of others
        sql, params = on_events[0]
        with g.engine.connect() as c:
            plan = [r[-1] for r in c.exec_driver_sql("EXPLAIN QUERY PLAN " + sql, params)]
        assert any("ix_event_capture_hash_occurred_at" in p for p in plan), plan

        # a frame set whose only event is from an earlier attempt: none, again one query
        seen.clear()
        assert _stored_event(g, TARGET, STARTED + dt.timedelta(seconds=5)) is None
        assert sum(_reads_events(sql) for sql, _ in seen) == 1
        # and resume never stored anything itself
        assert len(g.events(capture_hash=TARGET, limit=None)) == 2


def test_resume_finds_a_refusal_with_its_reason(tmp_path):
    with Gallery(tmp_path / "g.sqlite", create=True) as g:
        refused = g.record_failed_capture(
            "frame set comes from rig 'x'",
            stage="calibration",
            capture_hash=TARGET,
            source_path="inbox/w",
            occurred_at=STARTED + dt.timedelta(seconds=1),
        )
        found = _stored_event(g, TARGET, STARTED)
        assert (found.id, found.reason) == (refused, "frame set comes from rig 'x'")
