"""Calibrations and trained models are one concept (named arrays, one active per key):
the same array rule and the same locking, on SQLite and PostgreSQL (see conftest.py)."""

from __future__ import annotations

import threading

import numpy as np
import pytest
import sqlalchemy as sa

from gallery_db import Gallery
from gallery_db._models import CalibrationArray, ModelArray


def _store_calibration(g, arrays, **kw):
    return g.store_calibration("rig-a", 3, arrays, **kw)


def _store_model(g, arrays, **kw):
    return g.store_model("descriptor", "normal-map", "v/1", arrays, **kw)


STORES = {
    "calibration": (_store_calibration, "activate_calibration", "active_calibration", "rig-a"),
    "model": (_store_model, "activate_model", "active_model", "descriptor"),
}
ARRAY_ROWS = {"calibration": CalibrationArray, "model": ModelArray}


@pytest.mark.parametrize("concept", list(STORES))
@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.array([1, "a"], dtype=object), r"^arrays\['bad'\] must not be an object array"),
        (np.zeros(2, dtype=[("x", "<f4"), ("y", "<i4")]), r"^arrays\['bad'\] must have a plain"),
        ([1.0, 2.0], r"^arrays\['bad'\] must be a numpy array; got list$"),
    ],
    ids=["object", "structured", "list"],
)
def test_calibrations_and_models_refuse_the_same_arrays(gallery, concept, value, message):
    store = STORES[concept][0]
    with pytest.raises(ValueError, match=message) as info:
        store(gallery, {"good": np.zeros(3), "bad": value})
    assert "\n" not in str(info.value)
    assert gallery.calibrations() == [] and gallery.models() == []


@pytest.mark.parametrize("concept", list(STORES))
def test_calibrations_and_models_keep_the_same_arrays_bit_for_bit(gallery, concept):
    """What a model may hold (strings, big-endian, datetimes) a calibration may hold too."""
    store, _, active, key = STORES[concept]
    arrays = {
        "labels": np.array(["ann", "Zoë", ""]),
        "big_endian": np.arange(-2, 3, dtype=">i4"),
        "times": np.array(["2026-03-01T12:00"], dtype="datetime64[ns]"),
        "half": np.array([np.inf, -0.0, 6e-8], dtype=np.float16),
    }
    store(gallery, arrays)
    stored = getattr(gallery, active)(key).arrays
    assert list(stored) == list(arrays)
    for name, want in arrays.items():
        want = want.astype(want.dtype.newbyteorder("="))
        assert stored[name].dtype == want.dtype and stored[name].tobytes() == want.tobytes()


@pytest.mark.parametrize("concept", list(STORES))
@pytest.mark.parametrize("second", ["store", "activate"])
def test_a_booth_waits_while_another_is_activating(gallery, concept, second):
    """Booth A is inside its store (old row deactivated, new one not committed); booth B's
    store or activation of the same key waits for A instead of failing, then wins."""
    store, activate, active, key = STORES[concept]
    first = store(gallery, {"a": np.zeros(1)})
    other = Gallery(gallery.url.render_as_string(hide_password=False), data_dir=gallery.data_dir)
    inside, release = threading.Event(), threading.Event()
    results, errors = {}, []

    def hold(mapper, connection, target):
        if threading.current_thread().name == "booth-a":
            inside.set()
            release.wait(10)

    def booth_a():
        results["a"] = store(gallery, {"a": np.ones(1)})

    def booth_b():
        try:
            if second == "store":
                results["b"] = store(other, {"b": np.ones(2)})
            else:
                getattr(other, activate)(first)
                results["b"] = first
        except Exception as exc:  # reported by the assertion below
            errors.append(exc)

    rows = ARRAY_ROWS[concept]
    sa.event.listen(rows, "before_insert", hold)
    a = threading.Thread(target=booth_a, name="booth-a")
    b = threading.Thread(target=booth_b, name="booth-b")
    try:
        a.start()
        assert inside.wait(10), "booth A never reached its insert"
        b.start()
        b.join(0.5)
        waited = b.is_alive()
        release.set()
        a.join(10)
        b.join(20)
    finally:
        release.set()
        sa.event.remove(rows, "before_insert", hold)
        other.close()
    assert not a.is_alive() and not b.is_alive()
    assert errors == []
    assert waited, "booth B did not wait for booth A's transaction"
    assert getattr(gallery, active)(key).id == results["b"] != results["a"]
