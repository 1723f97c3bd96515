"""Right to erasure: deleting a subject leaves nothing of it, in the database or on disk."""

from __future__ import annotations

import numpy as np
import pytest
import sqlalchemy as sa

from gallery_db import StoredFileError
from gallery_db._models import Base
from tests.gallery_db._helpers import KIND, VERSION, capture

VICTIM = "victim-7f3a9c"


def _everything(gallery):
    """Every row of every table, as (table, column, value) triples."""
    out = []
    with gallery.engine.connect() as connection:
        for table in Base.metadata.sorted_tables:
            for row in connection.execute(sa.select(table)).mappings():
                out.extend((table.name, col, value) for col, value in row.items())
    return out


def _enrol_with_files(gallery, rng, subject_id, n=2):
    captures = []
    for k in range(n):
        files = {}
        for role in ("normals_png", "height_npy"):
            path = gallery.file_path(subject_id, f"s{k}_{role}.bin")
            path.write_bytes(rng.bytes(64))
            files[role] = path
        captures.append(capture(rng, f"{subject_id}-{k}", session=str(k), files=files))
    gallery.enroll(subject_id, captures, name=f"Name of {subject_id}")
    return captures


def test_erasure_leaves_nothing_of_the_subject(gallery):
    rng = np.random.default_rng(0)
    victim_caps = _enrol_with_files(gallery, rng, VICTIM)
    other_caps = _enrol_with_files(gallery, rng, "keeper")
    with gallery.engine.connect() as connection:
        victim_pk = connection.execute(
            sa.text("SELECT id FROM subject WHERE external_id = :e"), {"e": VICTIM}
        ).scalar_one()
    victim_hashes = [c.content_hash for c in victim_caps]
    victim_paths = [p for c in victim_caps for p in c.files.values()]

    ident = gallery.record_identification(
        [(VICTIM, 0.9), ("keeper", 0.5)], decision="known", threshold=0.7, capture_hash="probe-1"
    )
    only_victim = gallery.record_identification([(VICTIM, 0.8)], decision="known", threshold=0.7)
    verify = gallery.record_verification(
        VICTIM, 0.95, decision="accept", threshold=0.7, capture_hash=victim_hashes[0]
    )
    failed = gallery.record_failed_capture("no face found", stage="face", subject_id=VICTIM)
    keeper_verify = gallery.record_verification("keeper", 0.9, decision="accept", threshold=0.7)

    report = gallery.delete_subject(VICTIM)
    assert (report.captures, report.templates, report.candidate_entries) == (2, 2, 2)
    assert report.events_unlinked == 2 and report.files_missing == ()
    assert sorted(report.files_deleted) == sorted(victim_paths)

    # the database: no row names the subject, its captures, hashes or files
    subject_fks = {
        (fk.parent.table.name, fk.parent.name)
        for table in Base.metadata.sorted_tables
        for fk in table.foreign_keys
        if fk.column.table.name == "subject"
    }
    assert subject_fks == {
        ("capture", "subject_id"),
        ("data_key", "subject_id"),
        ("event", "subject_id"),
        ("event_candidate", "subject_id"),
    }
    forbidden = {VICTIM, f"Name of {VICTIM}", *victim_hashes, *victim_paths}
    for table, column, value in _everything(gallery):
        assert not (isinstance(value, str) and any(f in value for f in forbidden)), (table, column)
        if (table, column) in subject_fks:
            assert value != victim_pk, (table, column)
    assert not gallery.has_subject(VICTIM)
    assert all(c.subject != VICTIM for e in gallery.events(limit=None) for c in e.candidates)

    # the files: deleted, and the subject's folder with them; the other subject's intact
    for path in victim_paths:
        assert not (gallery.data_dir / path).exists()
    assert not (gallery.data_dir / VICTIM).exists()
    for c in other_caps:
        assert all(p.endswith(".bin") and open(p, "rb").read() for p in c.files.values())

    # the events stay as anonymous records
    e = gallery.event(ident)
    assert [(c.rank, c.subject) for c in e.candidates] == [(2, "keeper")]
    assert gallery.event(only_victim).candidates == ()
    v = gallery.event(verify)
    assert (v.subject_id, v.decision, v.capture_hash) == (None, "accept", None)
    assert gallery.event(failed).subject_id is None
    assert gallery.event(keeper_verify).subject_id == "keeper"

    # the other subject is untouched
    assert gallery.subject("keeper").n_templates == 2
    tm = gallery.template_matrix(KIND, VERSION)
    assert set(tm.subject_ids.tolist()) == {"keeper"}


def test_erasure_reports_missing_and_undeletable_files(gallery):
    rng = np.random.default_rng(1)
    missing = gallery.file_path("m", "gone.bin")
    missing.write_bytes(b"gone")
    folder = gallery.file_path("m", "a_folder")
    present = gallery.file_path("m", "here.bin")
    present.write_bytes(b"x")
    folder.write_bytes(b"to be a folder")
    gallery.enroll("m", [capture(rng, "m", files={"a": missing, "b": present, "c": folder})])
    missing.unlink()
    folder.unlink()
    folder.mkdir()
    with pytest.raises(StoredFileError, match=r"erased from the database .* but 1 stored file"):
        gallery.delete_subject("m")
    assert not gallery.has_subject("m")  # the database transaction committed first
    assert not present.exists()


def test_erasure_report_counts_missing_files(gallery):
    rng = np.random.default_rng(2)
    gone = gallery.file_path("n", "gone.bin")
    gone.write_bytes(b"soon gone")
    gallery.enroll("n", [capture(rng, "n", files={"a": gone})])
    gone.unlink()
    report = gallery.delete_subject("n")
    assert report.files_missing == (str(gone),) and report.files_deleted == ()


def test_sqlite_file_bytes_hold_nothing_of_an_erased_subject(tmp_path):
    """Not only no row: the SQLite file and its log no longer contain the subject's bytes."""
    from gallery_db import Gallery

    rng = np.random.default_rng(3)
    path = tmp_path / "g.sqlite"
    with Gallery(path, create=True, data_dir=tmp_path / "files") as g:
        caps = [capture(rng, f"{VICTIM}-{k}") for k in range(3)]
        g.enroll(VICTIM, caps, name="Secret Name")
        g.enroll("keeper", [capture(rng, "keeper")])
        g.record_identification([(VICTIM, 0.9)], decision="known", threshold=0.5)
        template = caps[0].templates[0].data.tobytes()

        def raw():
            return b"".join(p.read_bytes() for p in tmp_path.glob("g.sqlite*"))

        assert VICTIM.encode() in raw()  # the check can fail (templates are sealed: never plain)
        g.delete_subject(VICTIM)
        data = raw()
        assert VICTIM.encode() not in data
        assert b"Secret Name" not in data
        assert template not in data
        assert caps[1].content_hash.encode() not in data
        assert b"keeper" in data
