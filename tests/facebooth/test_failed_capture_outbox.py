"""A failed-capture event the busy gallery refuses is kept in the outbox, replayed once."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

import facebooth.booth._booth as booth_module
from capture import FrameSet, load_rig, save_frameset
from facebooth.booth import Booth, CaptureRejected
from facebooth.booth._outbox import read_outbox, replay_outbox
from gallery_db import Gallery, GalleryBusyError

RIG = "photoface-default"


@pytest.fixture
def refused_walker(tmp_path):
    """A frame set of the booth's size from another rig: refused before any reconstruction."""
    rig = load_rig(RIG)
    width, height = rig.image_size
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (4, height, width)).astype(np.float32) / 255
    frameset = FrameSet(frames, ("L1", "L2", "L3", "L4"), rig="another-rig", bit_depth=8)
    return save_frameset(frameset, tmp_path / "inbox" / "carol_2026-12-24")


@pytest.fixture
def locked(tmp_path, monkeypatch):
    """A gallery (``db``) whose write lock another connection holds; booths wait 0.2 s."""
    db = str(tmp_path / "gallery.sqlite")
    Gallery(db, create=True).close()
    monkeypatch.setattr(
        booth_module,
        "open_gallery",
        lambda url=None, create=False, migrate=False: Gallery(url, busy_timeout=0.2, write_tries=2),
    )
    other = sqlite3.connect(db, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    yield db, other
    other.close()


def _failed_events(db):
    with Gallery(db) as g:
        return g.events(kind="failed_capture", limit=None)


def test_refusal_is_reported_kept_and_replayed_once(locked, refused_walker, tmp_path):
    db, other = locked
    box = tmp_path / "box"
    with Booth(db, need_models=False, booth_id="b-7") as booth:
        with pytest.raises(CaptureRejected, match="another-rig") as info:
            booth.identify(refused_walker, outbox=box)
    assert info.value.stage == "calibration" and info.value.kept is not None
    (kept,), unreadable = read_outbox(box)
    assert unreadable == [] and kept.path == info.value.kept and kept.kind == "failed_capture"
    assert kept.path.stat().st_mode & 0o777 == 0o600
    assert kept.event["source_path"] == str(refused_walker)
    other.rollback()  # the gallery is back
    assert _failed_events(db) == []

    with Gallery(db) as g:
        first = replay_outbox(g, box)
        assert len(first.stored) == 1 and first.error is None and first.refused == []
        again = replay_outbox(g, box)
        assert again.stored == [] and again.already_stored == []
    (event,) = _failed_events(db)
    assert event.id == first.stored[0]["event_id"]
    assert (event.stage, event.booth_id, event.rig) == ("calibration", "b-7", "another-rig")
    assert event.source_path == str(refused_walker) and "another-rig" in event.reason
    assert event.capture_hash == kept.capture_hash and event.occurred_at == kept.occurred_at


def test_a_claimed_refusal_already_stored_is_not_stored_again(locked, refused_walker, tmp_path):
    db, other = locked
    box = tmp_path / "box"
    with Booth(db, need_models=False) as booth:
        with pytest.raises(CaptureRejected):
            booth.identify(refused_walker, outbox=box)
    other.rollback()
    (kept,), _ = read_outbox(box)
    doc = json.loads(kept.path.read_text())
    with Gallery(db) as g:
        stored = replay_outbox(g, box).stored[0]["event_id"]
        # as if a replay had committed and stopped before removing its claimed file
        kept.path.with_suffix(".storing").write_text(json.dumps(doc))
        report = replay_outbox(g, box)
    assert report.stored == [] and [r["event_id"] for r in report.already_stored] == [stored]
    assert len(_failed_events(db)) == 1 and list(box.iterdir()) == [box / ".replay.lock"]


def test_without_an_outbox_the_gallery_error_is_raised(locked, refused_walker):
    db, _ = locked
    with Booth(db, need_models=False) as booth:
        with pytest.raises(GalleryBusyError, match="recording a failed capture") as info:
            booth.identify(refused_walker)
    assert "\n" not in str(info.value) and "INSERT" not in str(info.value)


def test_a_stored_refusal_keeps_nothing(tmp_path, refused_walker):
    db = str(tmp_path / "gallery.sqlite")
    box = tmp_path / "box"
    with Booth(db, need_models=False, create=True) as booth:
        with pytest.raises(CaptureRejected) as info:
            booth.identify(refused_walker, outbox=box)
    assert info.value.kept is None and not box.exists()
    assert [e.stage for e in _failed_events(db)] == ["calibration"]
