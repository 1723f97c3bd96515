"""Rotating the master key re-wraps the data keys in bounded batches, in one transaction."""

from __future__ import annotations

import pytest
import sqlalchemy as sa

from gallery_db import KeyUnavailableError, MasterKey, _keys, _store
from tests.gallery_db._helpers import capture


def _wrapped(gallery):
    with gallery.engine.connect() as c:
        return c.execute(
            sa.text("SELECT subject_id, purpose, wrapped, master_key_id FROM data_key ORDER BY id")
        ).all()


def _enrol(gallery, n):
    import numpy as np

    rng = np.random.default_rng(0)
    for i in range(n):
        gallery.enroll(f"r-{i}", [capture(rng, f"r{i}")])


def test_rotation_goes_in_batches_and_opens_under_the_new_key(gallery, monkeypatch):
    _enrol(gallery, 8)  # 8 subject keys, the index key and the events key
    monkeypatch.setattr(_store, "REWRAP_BATCH", 3)
    batches = []

    def count(conn, cursor, sql, params, context, many):
        if sql.lstrip().upper().startswith("UPDATE DATA_KEY"):
            batches.append(len(params) if many else 1)

    sa.event.listen(gallery.engine, "before_cursor_execute", count)
    new = MasterKey.generate("test")
    assert gallery.rotate_master_key(new) == 10
    assert sorted(batches) == [1, 3, 3, 3]  # 10 keys, at most 3 held at once
    for subject_pk, purpose, wrapped, key_id in _wrapped(gallery):
        assert key_id == new.key_id
        _keys.unseal(
            new.key, bytes(wrapped), _keys.wrap_aad(gallery.gallery_id, purpose, subject_pk), "k"
        )
    assert gallery.master_key_id == new.key_id
    assert gallery.subject("r-7").n_templates == 1


def test_a_rotation_that_fails_in_a_later_batch_changes_nothing(gallery, monkeypatch):
    _enrol(gallery, 8)
    before = _wrapped(gallery)
    old = gallery._master_key()
    monkeypatch.setattr(_store, "REWRAP_BATCH", 3)
    seal, calls = _keys.seal, []

    def seal_then_fail(*args):
        calls.append(1)
        if len(calls) == 7:  # in the third batch, after two were written
            raise KeyUnavailableError("injected failure")
        return seal(*args)

    monkeypatch.setattr(_keys, "seal", seal_then_fail)
    with pytest.raises(KeyUnavailableError, match="injected"):
        gallery.rotate_master_key(MasterKey.generate("test"))
    monkeypatch.undo()
    assert _wrapped(gallery) == before and gallery.master_key_id == old.key_id
    with gallery.engine.connect() as c:
        setting = c.execute(
            sa.text("SELECT value FROM setting WHERE key = :k"), {"k": _keys.MASTER_KEY_ID_SETTING}
        ).scalar_one()
    assert old.key_id in str(setting)
