"""Encryption at rest and crypto-shredding: what the database bytes hold, keys, rotation, migration."""

from __future__ import annotations

import os
import shutil
import sqlite3
import stat
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from gallery_db import Gallery, KeyUnavailableError, MasterKey, _keys, key_file
from tests.gallery_db._helpers import KIND, VERSION, capture

VICTIM = "victim-7f3a9c"
NAME = "Secret Name Q"


def _raw(folder: Path, stem: str) -> bytes:
    return b"".join(p.read_bytes() for p in sorted(folder.glob(stem + "*")) if p.is_file())


def _enrol(g, rng):
    caps = [capture(rng, f"{VICTIM}-{k}", source_path=f"/inbox/{VICTIM}/{k}") for k in range(3)]
    g.enroll(VICTIM, caps, name=NAME)
    g.enroll("keeper", [capture(rng, "keeper")], name="Keeper Name")
    return caps


def _secrets(caps):
    """The victim's plaintext: template bytes (raw and as stored), name, content hashes."""
    out = [NAME.encode()]
    for c in caps:
        out += [t.data.astype("<f4").tobytes() for t in c.templates]
        out += [c.content_hash.encode(), bytes.fromhex(c.content_hash)]
    return out


def test_sqlite_erasure_with_a_reader_open_leaves_only_unreadable_ciphertext(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "g.sqlite"
    with Gallery(path, create=True, data_dir=tmp_path / "files") as g:
        caps = _enrol(g, rng)
        g.record_failed_capture(
            "no face", stage="face", subject_id=VICTIM, source_path=f"/in/{VICTIM}"
        )
        victim_pk = (
            g.engine.connect()
            .execute(sa.text("SELECT id FROM subject WHERE external_id = :e"), {"e": VICTIM})
            .scalar_one()
        )
        # another reader holds a snapshot: the checkpoint cannot move the log into the file
        reader = sqlite3.connect(path)
        reader.execute("BEGIN")
        reader.execute("SELECT count(*) FROM template").fetchone()
        copy = tmp_path / "copy"
        copy.mkdir()
        for p in tmp_path.glob("g.sqlite*"):
            shutil.copy(p, copy / p.name)  # a backup made before the erasure
        report = g.delete_subject(VICTIM, replace_master_key=True)
        data = _raw(tmp_path, "g.sqlite")
        reader.close()
        assert report.data_keys_destroyed == 1 and report.master_key_replaced
        assert report.log_checkpointed is False and report.event_paths_cleared == 1
        for secret in _secrets(caps):
            assert secret not in data
            assert secret not in _raw(copy, "g.sqlite")  # never stored in plaintext at all
        assert g.template_matrix(KIND, VERSION).subject_ids.tolist() == ["keeper"]
        # the copy's sealed templates: no key left opens them
        old = sqlite3.connect(copy / "g.sqlite")
        rows = old.execute(
            "SELECT t.id, t.kind, t.version, t.shape, t.data FROM template t JOIN capture c "
            "ON t.capture_id = c.id WHERE c.subject_id = ?",
            (victim_pk,),
        ).fetchall()
        wrapped = old.execute(
            "SELECT wrapped FROM data_key WHERE subject_id = ?", (victim_pk,)
        ).fetchone()[0]
        old.close()
        assert len(rows) == 3
        with g._read("test") as s:
            remaining = {
                pk: g._subject_key(s, pk)
                for pk in s.execute(
                    sa.text("SELECT subject_id FROM data_key WHERE subject_id IS NOT NULL")
                ).scalars()
            }
        master = g._master_key()
        with pytest.raises(KeyUnavailableError):
            _keys.unseal(
                master.key, wrapped, _keys.wrap_aad(g.gallery_id, "subject", victim_pk), "k"
            )
        for template_id, kind, version, shape, blob in rows:
            import json

            associated = _keys.template_aad(
                g.gallery_id, victim_pk, template_id, kind, version, json.loads(shape)
            )
            for key in remaining.values():
                with pytest.raises(KeyUnavailableError):
                    _keys.unseal(key, blob, associated, "t")
    # and the copy as a gallery: its key is gone
    with Gallery(copy / "g.sqlite") as c:
        with pytest.raises(KeyUnavailableError, match="master key"):
            c.template_matrix(KIND, VERSION)


def test_a_template_blob_moved_to_another_subject_does_not_open(gallery):
    rng = np.random.default_rng(1)
    gallery.enroll("a-1", [capture(rng, "a")])
    gallery.enroll("b-1", [capture(rng, "b")])
    with gallery.engine.begin() as c:
        blobs = c.execute(sa.text("SELECT id, data FROM template ORDER BY id")).all()
        c.execute(
            sa.text("UPDATE template SET data = :d WHERE id = :i"),
            {"d": blobs[0][1], "i": blobs[1][0]},
        )
    with pytest.raises(KeyUnavailableError, match="does not open"):
        gallery.template_matrix(KIND, VERSION)


def test_postgres_erasure_leaves_no_plaintext_in_table_data(db_url, tmp_path):
    if not db_url.startswith("postgresql"):
        pytest.skip("PostgreSQL only (the SQLite case has its own test)")
    rng = np.random.default_rng(2)
    with Gallery(db_url, create=True, data_dir=tmp_path / "f") as g:
        caps = _enrol(g, rng)
        g.delete_subject(VICTIM)
        with g.engine.connect() as c:
            tables = [
                r[0]
                for r in c.execute(
                    sa.text("SELECT tablename FROM pg_tables WHERE schemaname = current_schema()")
                )
            ]
            dump = b""
            for t in tables:
                for row in c.execute(sa.text(f'SELECT * FROM "{t}"')):
                    dump += repr(tuple(row)).encode()
                    dump += b"".join(v for v in row if isinstance(v, bytes | memoryview))
            # the heap pages themselves (dead tuples too), where pageinspect is available
            try:
                c.execute(sa.text("CREATE EXTENSION IF NOT EXISTS pageinspect"))
                for t in tables:
                    n = c.execute(sa.text(f"SELECT pg_relation_size('\"{t}\"') / 8192")).scalar()
                    for page in range(int(n)):
                        dump += bytes(
                            c.execute(sa.text(f"SELECT get_raw_page('\"{t}\"', {page})")).scalar()
                        )
            except sa.exc.DBAPIError:
                pass
    for secret in _secrets(caps):
        assert secret not in dump


def test_new_sqlite_gallery_files_are_0600(tmp_path):
    old = os.umask(0o022)
    try:
        path = tmp_path / "g.sqlite"
        with Gallery(path, create=True, data_dir=tmp_path / "files") as g:
            rng = np.random.default_rng(3)
            f = g.file_path("s-1", "normals.bin")
            f.write_bytes(b"plain normals")
            f.chmod(0o644)
            g.enroll("s-1", [capture(rng, "s", files={"normals": f})])
            modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in tmp_path.glob("g.sqlite*")}
            assert set(modes) >= {"g.sqlite", "g.sqlite-wal", "g.sqlite-shm"}
            assert set(modes.values()) == {0o600}, modes
            assert stat.S_IMODE(f.stat().st_mode) == 0o600
            assert b"plain normals" not in f.read_bytes()
            cap = g.captures("s-1")[0]
            assert g.read_file(cap.id, "normals") == b"plain normals"
        assert stat.S_IMODE(key_file(g.gallery_id).stat().st_mode) == 0o600
        assert not any(p.suffix == ".key" for p in tmp_path.rglob("*"))  # never in the gallery
    finally:
        os.umask(old)


def test_a_missing_key_refuses_reads_in_one_line(tmp_path):
    path = tmp_path / "g.sqlite"
    with Gallery(path, create=True) as g:
        g.enroll("s-1", [capture(np.random.default_rng(4), "s")], name="N")
        kf = key_file(g.gallery_id)
    kf.rename(tmp_path / "elsewhere.key")
    with Gallery(path) as g:
        assert g.count_subjects() == 1  # counts need no key
        for read in (
            lambda: g.template_matrix(KIND, VERSION),
            lambda: g.templates(KIND, VERSION),
            lambda: g.subjects(),
            lambda: g.captures("s-1"),
        ):
            with pytest.raises(KeyUnavailableError) as info:
                read()
            message = str(info.value)
            assert "\n" not in message and "no key file" in message and str(kf) in message
        with pytest.raises(KeyUnavailableError):
            g.enroll("s-2", [capture(np.random.default_rng(5), "t")])


def test_rotate_keeps_everything_readable_and_the_old_key_opens_nothing(gallery):
    rng = np.random.default_rng(6)
    gallery.enroll("a-1", [capture(rng, "a")], name="Ann")
    gallery.enroll("b-1", [capture(rng, "b")])
    before = gallery.template_matrix(KIND, VERSION).matrix.copy()
    old = gallery._master_key()
    new = MasterKey.generate("test")
    assert gallery.rotate_master_key(new) == 4  # two subjects, the index and the events key
    assert np.array_equal(gallery.template_matrix(KIND, VERSION).matrix, before)
    assert gallery.subject("a-1").name == "Ann"
    with gallery.engine.connect() as c:
        rows = c.execute(
            sa.text("SELECT subject_id, purpose, wrapped, master_key_id FROM data_key")
        ).all()
    for subject_pk, purpose, wrapped, key_id in rows:
        assert key_id == new.key_id
        associated = _keys.wrap_aad(gallery.gallery_id, purpose, subject_pk)
        with pytest.raises(KeyUnavailableError):
            _keys.unseal(old.key, bytes(wrapped), associated, "k")
        _keys.unseal(new.key, bytes(wrapped), associated, "k")


def test_erasure_report_names_the_pending_model_label(gallery):
    rng = np.random.default_rng(7)
    gallery.enroll("p-1", [capture(rng, "p")])
    gallery.enroll("q-1", [capture(rng, "q")])
    model_id = gallery.store_model(
        "descriptor",
        "normals-pca-lda",
        "v1",
        {"classes": np.array(["p-1", "q-1"]), "mean": np.zeros(3)},
        meta={},
        activate=True,
    )
    report = gallery.delete_subject("p-1")
    assert report.models_with_label == (f"descriptor model {model_id} (normals-pca-lda v1)",)
    assert any("retrain" in p and "p-1" in p for p in report.pending)


BEFORE = Path("/tmp/before")


@pytest.mark.skipif(
    not (BEFORE / "gallery_db").is_dir(), reason="no pre-change copy at /tmp/before"
)
def test_a_plaintext_gallery_of_the_old_code_is_sealed_by_upgrade(tmp_path):
    path = tmp_path / "old.sqlite"
    files = tmp_path / "old_files"
    script = f"""
import numpy as np, hashlib, sys
from gallery_db import Gallery, CaptureData, TemplateData
rng = np.random.default_rng(8)
with Gallery({str(path)!r}, create=True, data_dir={str(files)!r}) as g:
    for i in range(3):
        f = g.file_path(f"old-{{i}}", "mesh.bin"); f.write_bytes(b"MESH of old-%d" % i)
        ts = [TemplateData("normals", "v1", rng.standard_normal(16).astype(np.float32)),
              TemplateData("cone", "v1", rng.standard_normal((6, 3)).astype(np.float32))]
        g.enroll(f"old-{{i}}", [CaptureData(hashlib.sha256(b"c%d" % i).hexdigest(), "rig-a", ts,
                 source_path=f"/src/old-{{i}}", files={{"mesh": f}})], name=f"Old Name {{i}}")
    np.save(sys.stdout.buffer, g.template_matrix("normals", "v1").matrix)
    np.save(sys.stdout.buffer, np.stack([t.data for t in g.templates("cone", "v1")]))
"""
    env = {**os.environ, "PYTHONPATH": str(BEFORE)}
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, cwd=tmp_path, capture_output=True, check=True
    )
    import io

    buf = io.BytesIO(out.stdout)
    vectors, cones = np.load(buf), np.load(buf)
    assert vectors[0].tobytes() in _raw(tmp_path, "old.sqlite")  # plaintext before
    from gallery_db import make_engine, upgrade

    engine = make_engine(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        before, after = upgrade(engine)
    engine.dispose()
    assert (before, after) == ("0003", "0004")
    assert any("key file" in str(w.message) for w in caught)
    data = _raw(tmp_path, "old.sqlite")
    for row in vectors:
        assert row.tobytes() not in data
    assert b"Old Name" not in data and hashlib_hex(b"c0") not in data
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    with Gallery(path, data_dir=files) as g:
        assert np.array_equal(g.template_matrix("normals", "v1").matrix, vectors)
        assert np.array_equal(np.stack([t.data for t in g.templates("cone", "v1")]), cones)
        assert [s.name for s in g.subjects()] == [f"Old Name {i}" for i in range(3)]
        c = g.captures("old-1")[0]
        assert c.source_path == "/src/old-1" and c.content_hash == hashlib_hex(b"c1").decode()
        assert g.find_capture(hashlib_hex(b"c2").decode()).subject_id == "old-2"
        assert b"MESH" not in Path(c.files["mesh"]).read_bytes()
        assert g.read_file(c.id, "mesh") == b"MESH of old-1"


def hashlib_hex(b: bytes) -> bytes:
    import hashlib

    return hashlib.sha256(b).hexdigest().encode()
