"""``facebooth watch``: every item in isolation, pauses instead of exits, resume by content
hash and attempt, fresh results for frame sets dropped again, incomplete items timed out.

The booth is the synthetic one (walkers rendered, the rig calibrated from the rendered
sphere, every walker through the real pipeline); only the training population of the
descriptor is made from two reconstructions (one of them enrolled), so that the fixture takes
seconds.
"""

import dataclasses
import json
import os
import shutil
import sqlite3
import struct
import threading
import time
import zlib

import numpy as np
import pytest

from facebooth.booth import Booth
from facebooth.cli._main import main


def _walker(root, subject, session):
    return root / "data" / "walkers" / f"s{subject:04d}" / f"session{session}"


@pytest.fixture(scope="module")
def booth_root(tmp_path_factory):
    """Synthetic walkers and a gallery with a calibration, models and s0000 enrolled."""
    from facebooth.booth import _services

    root = tmp_path_factory.mktemp("watch")
    synth = ["synth", "--subjects", "2", "--sessions", "1", "--seed", "7", "--no-motion"]
    assert main([*synth, "--out", str(root / "data")]) == 0
    db = str(root / "gallery.sqlite")
    sphere = str(root / "data" / "calibration" / "sphere")
    calibrate = ["calibrate", sphere, "--rig", "photoface-default", "--store", "--table-size"]
    assert main([*calibrate, "1000", "--db", db]) == 0
    with Booth(db, need_models=False) as booth:
        captures = [booth.reconstruct(_walker(root, s, 0), align=True) for s in (0, 1)]
        faces = [c.aligned for c in captures]
        rng = np.random.default_rng(0)
        population, labels = [], []
        for person in range(8):
            offset = rng.normal(0.0, 0.05, 3)
            for _ in range(3):
                base = faces[person % 2].normals
                n = base + offset + rng.normal(0.0, 0.02, base.shape)
                n = n / np.linalg.norm(n, axis=-1, keepdims=True)
                face = dataclasses.replace(faces[person % 2], normals=n.astype(np.float32))
                population.append(face)
                labels.append(f"t{person}")
        models = _services.train_models(
            population, labels, matcher="cosine", holdout=0.25, require_support=False
        )
        models = _services.store_models(booth.gallery, models)
        # s0000 enrolled from the capture reconstructed above (Booth.enrol would redo it).
        c = captures[0]
        vector = _services.face_vector(c.reconstruction, models, aligned=c.aligned)
        data = _services.capture_data(
            c.frameset, c.reconstruction, vector, models, calibration_id=booth.calibration[1]
        )
        booth.gallery.enroll("s0000", [data])
    return root


@pytest.fixture
def db(booth_root, tmp_path):
    """A copy of the fixture's gallery for one test (its events are the test's own)."""
    src = booth_root / "gallery.sqlite"
    dst = tmp_path / "gallery.sqlite"
    for suffix in ("", "-wal", "-shm"):
        if os.path.exists(f"{src}{suffix}"):
            shutil.copy(f"{src}{suffix}", f"{dst}{suffix}")
    return str(dst)


def _watch(inbox, db, capsys, *extra):
    capsys.readouterr()
    code = main(["watch", str(inbox), "--db", db, "--once", *extra])
    captured = capsys.readouterr()
    lines = [json.loads(line) for line in captured.out.splitlines()]
    return code, {line["frameset"]: line for line in lines}, captured.err


def _hash(path):
    from capture import load_frameset
    from facebooth.booth._services import frameset_hash

    return frameset_hash(load_frameset(path))


def _identify_events(db, content_hash):
    from gallery_db import Gallery

    with Gallery(db) as g:
        return [e for e in g.events(kind="identify", limit=None) if e.capture_hash == content_hash]


def _frameset_json(folder, text):
    folder.mkdir()
    (folder / "frameset.json").write_text(text)


def _png_header(width, height):
    """A PNG that declares ``width`` x ``height`` 8-bit grey pixels (its data is a stub)."""

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + chunk(b"IEND", b"")
    )


def test_watch_processes_each_frame_set_once(booth_root, db, tmp_path, capsys):
    """Hostile items go to failed/ with a one-line reason; the good one behind them is
    identified; a restart processes nothing twice."""
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    _frameset_json(inbox / "a-empty-list", "[]")
    _frameset_json(inbox / "b-nested", "[" * 100_000)
    _frameset_json(inbox / "c-nested-objects", '{"a":' * 50_000 + "1" + "}" * 50_000)
    _frameset_json(
        inbox / "d-empty-frames", '{"format": "facebooth-frameset", "version": 1, "frames": []}'
    )
    doc = json.loads((_walker(booth_root, 1, 0) / "frameset.json").read_text())
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "e-outside")
    # Another walker's images, by a relative path out of the folder and by absolute paths.
    outside = dict(doc, frames=[dict(f, file="../z-good/" + f["file"]) for f in doc["frames"]])
    (inbox / "e-outside" / "frameset.json").write_text(json.dumps(outside))
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "g-absolute")
    absolute = [dict(f, file=str(inbox / "z-good" / f["file"])) for f in doc["frames"]]
    (inbox / "g-absolute" / "frameset.json").write_text(json.dumps(dict(doc, frames=absolute)))
    (inbox / "h-link").symlink_to(inbox / "z-good", target_is_directory=True)
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "f-huge-image")
    (inbox / "f-huge-image" / doc["frames"][0]["file"]).write_bytes(_png_header(20000, 20000))
    shutil.copytree(_walker(booth_root, 0, 0), inbox / "z-good")

    code, out, _ = _watch(inbox, db, capsys)
    assert code == 0
    failed = sorted(n for n, line in out.items() if line["status"] == "failed")
    assert failed == [
        "a-empty-list",
        "b-nested",
        "c-nested-objects",
        "d-empty-frames",
        "e-outside",
        "f-huge-image",
        "g-absolute",
        "h-link",
    ]
    for name in failed[:-1]:
        reason = (inbox / "failed" / name / "reason.txt").read_text()
        assert reason.count("\n") == 1 and reason.strip() == out[name]["reason"]
    assert "20000" in out["f-huge-image"]["reason"]
    assert (inbox / "failed" / "h-link").is_symlink()  # nothing written through the link
    assert (inbox / "failed" / "h-link.reason.txt").read_text().startswith("refused")
    assert out["z-good"]["status"] == "done"
    assert out["z-good"]["candidates"][0]["subject"] == "s0000"
    result = json.loads((inbox / "done" / "z-good" / "result.json").read_text())
    assert result["event_id"] == out["z-good"]["event_id"]
    assert not any((inbox / "processing").iterdir())
    # Nothing is processed twice on a restart.
    code, out, _ = _watch(inbox, db, capsys)
    assert code == 0 and out == {}


def test_any_exception_of_one_item_fails_that_item_only(
    booth_root, db, tmp_path, capsys, monkeypatch
):
    """MemoryError, RecursionError, OSError, a bug: the item goes to failed/ with its
    reason, and the next one is processed."""
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    errors = {
        "a": MemoryError(),
        "b": RecursionError("maximum recursion depth exceeded"),
        "c": PermissionError(13, "Permission denied"),
        "d": AttributeError("'list' object has no attribute 'get'"),
    }
    for name in errors:
        shutil.copytree(_walker(booth_root, 1, 0), inbox / name)

    def identify(self, path, *, top_k=5):
        raise errors[path.name]

    monkeypatch.setattr(Booth, "identify", identify)
    code, out, _ = _watch(inbox, db, capsys)
    assert code == 0
    assert sorted(out) == ["a", "b", "c", "d"]
    assert all(line["status"] == "failed" for line in out.values())
    assert "MemoryError" in out["a"]["reason"] and "RecursionError" in out["b"]["reason"]
    assert sorted(p.name for p in (inbox / "failed").iterdir()) == ["a", "b", "c", "d"]


def test_a_locked_gallery_pauses_and_the_same_item_succeeds(booth_root, db, tmp_path, capsys):
    """Another connection holds the write lock while the walker's event is written: the
    watcher waits and retries the same walker instead of exiting."""
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "w")
    reconstructed, locked = threading.Event(), threading.Event()
    original = Booth.reconstruct

    def reconstruct(self, *args, **kwargs):
        capture = original(self, *args, **kwargs)
        reconstructed.set()
        return capture

    def hold_lock():
        con = sqlite3.connect(db, isolation_level=None, timeout=10)
        try:
            con.execute("BEGIN IMMEDIATE")
            locked.set()
            reconstructed.wait(60)
            time.sleep(1.0)  # the watcher's write comes now and finds the lock held
            con.execute("ROLLBACK")
        finally:
            con.close()

    holder = threading.Thread(target=hold_lock)
    holder.start()
    try:
        assert locked.wait(10)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(Booth, "reconstruct", reconstruct)
            code, out, _ = _watch(inbox, db, capsys)
    finally:
        reconstructed.set()
        holder.join(30)
    assert code == 0
    assert out["w"]["status"] == "done" and out["w"]["event_id"] is not None
    assert (inbox / "done" / "w" / "result.json").is_file()
    assert not any((inbox / "processing").iterdir())
    assert len(_identify_events(db, _hash(_walker(booth_root, 1, 0)))) == 1


def test_pauses_back_off_and_are_bounded(booth_root, db, tmp_path, monkeypatch):
    """Each outage doubles the pause up to max_pause; the item stays in processing/ while
    paused, and is finished once the gallery answers."""
    import sqlalchemy as sa

    from facebooth.booth import InboxWatcher

    inbox = tmp_path / "inbox"
    inbox.mkdir()
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "w")
    slept, calls = [], []

    class Result:
        def to_dict(self):
            return {"decision": "unknown", "threshold": 0.5, "candidates": [], "event_id": 1}

    def identify(self, path, *, top_k=5):
        calls.append(path)
        assert path.parent.name == "processing"
        if len(calls) <= 5:
            raise sa.exc.OperationalError("INSERT", {}, Exception("database is locked"))
        return Result()

    monkeypatch.setattr(Booth, "identify", identify)
    notices = []
    with Booth(db) as booth:
        watcher = InboxWatcher(
            booth,
            inbox,
            first_pause=0.5,
            max_pause=3.0,
            sleep=slept.append,
            on_notice=lambda name, message: notices.append(message),
        )
        (outcome,) = watcher.run(once=True)
    assert outcome["status"] == "done" and outcome["frameset"] == "w"
    assert len(calls) == 6 and len(notices) == 5 and "retrying in 3 s" in notices[-1]
    assert sum(slept) == pytest.approx(0.5 + 1 + 2 + 3 + 3) and max(slept) <= 0.25


def test_a_frame_set_dropped_again_is_identified_afresh(booth_root, db, tmp_path, capsys):
    walker = _walker(booth_root, 0, 0)
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    shutil.copytree(walker, inbox / "w")
    code, out, _ = _watch(inbox, db, capsys)
    first = out["w"]["event_id"]
    assert code == 0 and first is not None
    # The same frames dropped again by the booth: a new attempt, a new event.
    shutil.copytree(walker, inbox / "w")
    code, out, _ = _watch(inbox, db, capsys)
    second = out["w"]["event_id"]
    assert code == 0 and second not in (None, first) and "resumed" not in out["w"]
    # The newest result is done/w, the earlier ones are kept as history.
    kept = {
        p.name: json.loads((p / "result.json").read_text())["event_id"]
        for p in (inbox / "done").iterdir()
    }
    assert kept == {"w": second, "w.1": first}
    assert len(_identify_events(db, _hash(walker))) == 2


def test_a_crash_after_the_event_was_stored_stores_no_second_one(
    booth_root, db, tmp_path, capsys, monkeypatch
):
    """Stopped between storing the event and writing result.json, then > 500 events by
    other walkers: the restart finds the event by content hash and attempt."""
    from gallery_db import Gallery

    walker = _walker(booth_root, 1, 0)
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    shutil.copytree(walker, inbox / "w")
    original = Booth.identify

    def identify_then_crash(self, *args, **kwargs):
        original(self, *args, **kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr(Booth, "identify", identify_then_crash)
    code, out, _ = _watch(inbox, db, capsys)
    monkeypatch.undo()
    assert code != 0 and out == {}
    assert (inbox / "processing" / "w").is_dir()
    (stored,) = _identify_events(db, _hash(walker))
    with Gallery(db) as g:
        for _ in range(520):
            g.record_identification([], decision="unknown", threshold=0.5, capture_hash="0" * 64)
    code, out, _ = _watch(inbox, db, capsys)
    assert code == 0
    assert out["w"]["status"] == "done" and out["w"]["resumed"] is True
    assert out["w"]["event_id"] == stored.id
    assert len(_identify_events(db, _hash(walker))) == 1
    assert json.loads((inbox / "done" / "w" / "result.json").read_text())["event_id"] == stored.id


def test_items_incomplete_past_the_timeout_go_to_failed(booth_root, db, tmp_path, capsys):
    inbox = tmp_path / "inbox"
    inbox.mkdir()
    doc = json.loads((_walker(booth_root, 1, 0) / "frameset.json").read_text())
    for name in ("missing-frame", "fresh"):
        shutil.copytree(_walker(booth_root, 1, 0), inbox / name)
        (inbox / name / doc["frames"][-1]["file"]).unlink()
    (inbox / "no-manifest").mkdir()
    shutil.copy(_walker(booth_root, 1, 0) / doc["frames"][0]["file"], inbox / "no-manifest")
    _frameset_json(inbox / "truncated", '{"format": "facebooth-frameset", "frames": [')
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "abandoned.part")
    old = time.time() - 1000
    for name in ("missing-frame", "no-manifest", "truncated", "abandoned.part"):
        for path in (inbox / name, *(inbox / name).iterdir()):
            os.utime(path, (old, old))
    code, out, _ = _watch(inbox, db, capsys)
    assert code == 0
    stale = ["abandoned.part", "missing-frame", "no-manifest", "truncated"]
    assert sorted(out) == stale
    for name in stale:
        assert out[name]["status"] == "failed" and out[name]["reason"].startswith("incomplete")
        assert (inbox / "failed" / name / "reason.txt").read_text().startswith("incomplete")
    assert (inbox / "fresh").is_dir()  # changed just now: it may still be being written
    # A short timeout takes the fresh one too.
    os.utime(inbox / "fresh", (time.time() - 5, time.time() - 5))
    for path in (inbox / "fresh").iterdir():
        os.utime(path, (time.time() - 5, time.time() - 5))
    code, out, _ = _watch(inbox, db, capsys, "--incomplete-timeout", "2")
    assert code == 0 and out["fresh"]["reason"].startswith("incomplete: frame file")


def test_a_crash_after_a_refusal_was_stored_stores_no_second_one(
    booth_root, db, tmp_path, capsys, monkeypatch
):
    """The failed-capture event of a refused walker is found again like an identify event."""
    from facebooth.booth import CaptureRejected
    from gallery_db import Gallery

    inbox = tmp_path / "inbox"
    inbox.mkdir()
    shutil.copytree(_walker(booth_root, 1, 0), inbox / "w")
    doc = json.loads((inbox / "w" / "frameset.json").read_text())
    (inbox / "w" / "frameset.json").write_text(json.dumps(dict(doc, rig="another-rig")))
    original = Booth.identify

    def refuse_then_crash(self, *args, **kwargs):
        try:
            original(self, *args, **kwargs)
        except CaptureRejected:
            raise KeyboardInterrupt from None

    monkeypatch.setattr(Booth, "identify", refuse_then_crash)
    code, out, _ = _watch(inbox, db, capsys)
    monkeypatch.undo()
    assert code != 0 and out == {} and (inbox / "processing" / "w").is_dir()
    code, out, _ = _watch(inbox, db, capsys)
    assert code == 0 and out["w"]["status"] == "failed" and "another-rig" in out["w"]["reason"]
    assert (inbox / "failed" / "w" / "reason.txt").is_file()
    with Gallery(db) as g:
        assert len(g.events(kind="failed_capture", limit=None)) == 1
