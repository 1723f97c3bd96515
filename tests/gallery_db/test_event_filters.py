"""``Gallery.events`` filters: by capture hash and time (indexed), checked in one place."""

from __future__ import annotations

import datetime as dt

import pytest
import sqlalchemy as sa

from gallery_db._models import Event

T0 = dt.datetime(2026, 12, 24, 9, 0, tzinfo=dt.UTC)


def _bulk(g, rows):
    with g.engine.begin() as c:
        c.execute(sa.insert(Event.__table__), rows)


def _event(kind, minutes, capture_hash, decision="unknown"):
    return {
        "kind": kind,
        "occurred_at": T0 + dt.timedelta(minutes=minutes),
        "decision": decision,
        "capture_hash": capture_hash,
    }


def test_filters_by_hash_time_and_kinds(gallery):
    _bulk(
        gallery,
        [
            _event("identify", 0, "aa"),
            _event("verify", 1, "aa", "accept"),
            _event("identify", 2, "bb"),
            _event("identify", 3, "aa"),
            _event("failed_capture", 4, "aa", "refused"),
        ],
    )
    minutes = lambda events: [int((e.occurred_at - T0).total_seconds() // 60) for e in events]  # noqa: E731
    assert minutes(gallery.events(capture_hash="aa")) == [4, 3, 1, 0]
    assert minutes(gallery.events(capture_hash="aa", since=T0 + dt.timedelta(minutes=1))) == [
        4,
        3,
        1,
    ]
    assert minutes(gallery.events(kind="identify", capture_hash="aa")) == [3, 0]
    both = gallery.events(kind=("identify", "failed_capture"), capture_hash="aa", limit=1)
    assert minutes(both) == [4]
    assert gallery.events(capture_hash="cc") == []
    assert minutes(gallery.events(since=T0 + dt.timedelta(minutes=2), limit=None)) == [4, 3, 2]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (
            {"kind": "enrol"},
            "kind must be one of 'identify', 'verify', 'failed_capture'; got 'enrol'",
        ),
        ({"kind": ()}, "kind must be one of .* or a non-empty sequence of them; got ()"),
        ({"kind": 3}, "kind must be one of .*; got 3"),
        ({"capture_hash": ""}, "capture_hash must be 1 to 128 printable characters"),
        ({"since": dt.datetime(2026, 1, 1)}, "since must be timezone-aware"),
        ({"since": "2026-01-01"}, "since must be a datetime; got str"),
        ({"limit": 0}, r"limit must be an int >= 1 or None; got 0"),
        ({"limit": True}, r"limit must be an int >= 1 or None; got True"),
        ({"limit": 2.5}, r"limit must be an int >= 1 or None; got 2.5"),
    ],
)
def test_bad_filters_are_refused_in_one_line(gallery, options, message):
    with pytest.raises(ValueError, match=message) as info:
        gallery.events(**options)
    assert "\n" not in str(info.value)


def test_the_hash_look_up_uses_the_index(tmp_path):
    from gallery_db import Gallery

    with Gallery(tmp_path / "g.sqlite", create=True) as g, g.engine.connect() as c:
        plan = c.exec_driver_sql(
            "EXPLAIN QUERY PLAN SELECT id FROM event WHERE kind IN ('identify', 'failed_capture') "
            "AND capture_hash = 'aa' AND occurred_at >= '2026-01-01' "
            "ORDER BY occurred_at DESC, id DESC LIMIT 1"
        ).all()
    details = [row[-1] for row in plan]
    assert any("ix_event_capture_hash_occurred_at" in d for d in details), details
    assert not any("TEMP B-TREE" in d for d in details), details  # newest first from the index
