"""Trained recognition models in the gallery, on SQLite and PostgreSQL (see conftest.py)."""

from __future__ import annotations

import datetime as dt
from dataclasses import dataclass

import numpy as np
import pytest
import sqlalchemy as sa

from gallery_db import (
    Gallery,
    GalleryError,
    NotFoundError,
    SchemaVersionError,
    downgrade,
    head_revision,
    make_engine,
    upgrade,
)
from gallery_db._models import ModelArray
from recognition import NormalMapDescriptor, WithinScatterMatcher

DESCRIPTOR_VERSION = NormalMapDescriptor.version


def _native(a: np.ndarray) -> np.ndarray:
    """``a`` in native byte order by swapping bytes (no value cast that could touch NaNs)."""
    if a.dtype.isnative:
        return a
    return a.byteswap().view(a.dtype.newbyteorder("="))


def _assert_bits_equal(got: np.ndarray, want: np.ndarray) -> None:
    want = _native(want)
    assert got.dtype == want.dtype
    assert got.shape == want.shape
    assert got.tobytes() == np.ascontiguousarray(want).tobytes()


def _random_bits(rng, dtype, shape):
    """Arrays of ``dtype`` with every bit pattern (NaN payloads, -0, subnormals, inf)."""
    dtype = np.dtype(dtype)
    n = int(np.prod(shape)) * dtype.itemsize
    raw = rng.integers(0, 256, size=n, dtype=np.uint8)
    return np.frombuffer(raw.tobytes(), dtype=dtype).reshape(shape).copy()


def _arrays(rng):
    f64 = _random_bits(rng, "<f8", (7, 5))
    f64[0, :4] = [np.nan, -0.0, np.inf, 5e-324]
    return {
        "f32": _random_bits(rng, "<f4", (3, 4, 2)),
        "f64": f64,
        "f64_big_endian": _random_bits(rng, ">f8", (6,)),
        "f64_fortran": np.asfortranarray(rng.standard_normal((4, 3))),
        "f64_strided": rng.standard_normal((6, 8))[::2, ::3],
        "f16": _random_bits(rng, "<f2", (5,)),
        "bool": rng.random((4, 4)) > 0.5,
        "i64": rng.integers(-(2**62), 2**62, size=9),
        "u8": rng.integers(0, 256, size=(2, 3), dtype=np.uint8),
        "i32_big": np.arange(-3, 3, dtype=">i4"),
        "c128": rng.standard_normal(3) + 1j * rng.standard_normal(3),
        "labels": np.array(["alice", "bob", "Zoë", "名前", ""]),
        "labels_big_endian": np.array(["x", "yy"], dtype=">U2"),
        "bytes": np.array([b"ab", b"\x00\xff"], dtype="S2"),
        "times": np.array(["2026-03-01T12:00", "1999-12-31T23:59"], dtype="datetime64[ns]"),
        "scalar": np.array(0.125),
        "empty": np.zeros((0, 3), np.float32),
    }


def test_round_trip_bit_for_bit(gallery):
    rng = np.random.default_rng(0)
    arrays = _arrays(rng)
    meta = {"params": {"n_components": 0.99, "lda": True}, "groups": ["normals", "albedo"]}
    t0 = dt.datetime(2026, 3, 1, 12, 0, tzinfo=dt.timezone(dt.timedelta(hours=-5)))
    model_id = gallery.store_model(
        "descriptor", "normals-pca-lda", DESCRIPTOR_VERSION, arrays, meta=meta, created_at=t0
    )
    for stored in (gallery.model(model_id), gallery.active_model("descriptor")):
        assert stored.id == model_id
        assert (stored.kind, stored.name, stored.version) == (
            "descriptor",
            "normals-pca-lda",
            DESCRIPTOR_VERSION,
        )
        assert stored.active and stored.meta == meta
        assert stored.created_at == t0 and stored.created_at.utcoffset() == dt.timedelta(0)
        assert list(stored.arrays) == list(arrays)  # insertion order kept
        for name, value in arrays.items():
            _assert_bits_equal(stored.arrays[name], value)
            assert stored.arrays[name].flags.writeable
        assert stored.arrays["labels"].dtype == np.dtype("<U5")
        assert stored.arrays["labels"].tolist() == ["alice", "bob", "Zoë", "名前", ""]
    # each read gives fresh arrays: changing one does not change the stored model
    first = gallery.model(model_id)
    first.arrays["f32"][...] = 0
    _assert_bits_equal(gallery.model(model_id).arrays["f32"], arrays["f32"])


def test_ten_megabytes_round_trip(gallery):
    rng = np.random.default_rng(1)
    big = rng.standard_normal((1280, 1024))  # 10 MiB of float64
    model_id = gallery.store_model("descriptor", "big", "1", {"components": big})
    _assert_bits_equal(gallery.model(model_id).arrays["components"], big)
    (info,) = gallery.models()
    assert info.nbytes == big.nbytes
    assert dict(info.array_shapes) == {"components": (1280, 1024)}
    assert dict(info.array_dtypes) == {"components": "<f8"}


def test_object_and_structured_arrays_are_refused(gallery):
    good = {"ok": np.zeros(3)}
    with pytest.raises(ValueError, match=r"arrays\['names'\] must not be an object array"):
        gallery.store_model("descriptor", "d", "1", {**good, "names": np.array(["a", 1], object)})
    structured = np.zeros(2, dtype=[("x", "<f4"), ("y", "<i4")])
    with pytest.raises(ValueError, match=r"arrays\['pts'\] must have a plain dtype .*structured"):
        gallery.store_model("descriptor", "d", "1", {"pts": structured})
    with pytest.raises(ValueError, match=r"arrays\['l'\] must be a numpy array; got list"):
        gallery.store_model("descriptor", "d", "1", {"l": [1.0, 2.0]})
    with pytest.raises(ValueError, match="arrays name must start with a letter or digit"):
        gallery.store_model("descriptor", "d", "1", {"bad name": np.zeros(1)})
    with pytest.raises(ValueError, match="arrays must be a mapping of name to ndarray; got list"):
        gallery.store_model("descriptor", "d", "1", [np.zeros(1)])
    with pytest.raises(ValueError, match="meta must be JSON-serialisable without NaN"):
        gallery.store_model("descriptor", "d", "1", good, meta={"x": float("nan")})
    with pytest.raises(ValueError, match="kind must start with a letter or digit"):
        gallery.store_model("no kind", "d", "1", good)
    with pytest.raises(ValueError, match="version must be 1 to 64 printable characters"):
        gallery.store_model("descriptor", "d", "", good)
    with pytest.raises(ValueError, match="activate must be a bool; got 'yes'"):
        gallery.store_model("descriptor", "d", "1", good, activate="yes")
    assert gallery.models() == []


def test_one_active_per_kind_and_switching(gallery):
    z = {"w": np.zeros(2)}
    d1 = gallery.store_model("descriptor", "normals-pca-lda", "v1", z)
    m1 = gallery.store_model("matcher", "within_scatter", "1", z)
    d2 = gallery.store_model("descriptor", "normals-pca-lda", "v2", z)
    d3 = gallery.store_model("descriptor", "normals-pca", "v1", z, activate=False)
    assert gallery.active_model("descriptor").id == d2
    assert gallery.active_model("matcher").id == m1  # other kinds are untouched
    assert not gallery.model(d1).active and not gallery.model(d3).active

    gallery.activate_model(d3)
    assert gallery.active_model("descriptor").id == d3
    assert [m.id for m in gallery.models("descriptor") if m.active] == [d3]
    gallery.activate_model(d3)  # activating the active one changes nothing
    assert gallery.active_model("descriptor").id == d3
    gallery.activate_model(d1)
    assert gallery.active_model("descriptor").id == d1
    assert gallery.active_model("matcher").id == m1

    infos = gallery.models()
    assert {m.id for m in infos} == {d1, d2, d3, m1}
    assert sum(m.active for m in infos) == 2
    assert {m.id for m in gallery.models("matcher")} == {m1}
    assert gallery.models("cone") == []
    stats = gallery.stats()
    assert stats.models == 4 and dict(stats.active_models) == {"descriptor": d1, "matcher": m1}

    # the database itself refuses a second active model of a kind
    with pytest.raises(sa.exc.IntegrityError), gallery.engine.begin() as connection:
        connection.execute(
            sa.text("UPDATE model SET active = :t WHERE id = :i"), {"t": True, "i": d2}
        )
    assert gallery.active_model("descriptor").id == d1


def test_newest_first_and_delete(gallery):
    z = {"w": np.zeros(2)}
    t = dt.datetime(2026, 1, 1, tzinfo=dt.UTC)
    old = gallery.store_model("descriptor", "d", "1", z, created_at=t)
    new = gallery.store_model("descriptor", "d", "2", z, created_at=t + dt.timedelta(days=1))
    assert [m.id for m in gallery.models()] == [new, old]
    with pytest.raises(GalleryError, match=f"model {new} is the active descriptor model; activate"):
        gallery.delete_model(new)
    gallery.delete_model(old)
    assert [m.id for m in gallery.models()] == [new]
    with gallery.engine.connect() as connection:
        left = connection.execute(sa.text("SELECT model_id FROM model_array")).scalars().all()
    assert left == [new]
    with pytest.raises(NotFoundError, match=f"no model {old} in the gallery"):
        gallery.delete_model(old)


def test_not_found_errors(gallery):
    with pytest.raises(
        NotFoundError,
        match=r"^no active descriptor model in the gallery: run `facebooth train --manifest FILE`$",
    ):
        gallery.active_model("descriptor")
    gallery.store_model("descriptor", "d", "1", {}, activate=False)
    with pytest.raises(
        NotFoundError,
        match=r"no active descriptor model in the gallery: activate one of the 1 stored",
    ):
        gallery.active_model("descriptor")
    with pytest.raises(NotFoundError, match="^no model 4242 in the gallery$"):
        gallery.model(4242)
    with pytest.raises(NotFoundError, match="^no model 4242 in the gallery$"):
        gallery.activate_model(4242)
    # a model without arrays (e.g. a plain Euclidean matcher) is a model too
    (info,) = gallery.models()
    assert info.nbytes == 0 and dict(info.array_shapes) == {}
    assert dict(gallery.model(info.id).arrays) == {}


def _count(gallery, table):
    with gallery.engine.connect() as connection:
        return connection.execute(sa.text(f"SELECT COUNT(*) FROM {table}")).scalar()


def test_bad_array_mid_store_leaves_nothing(gallery):
    previous = gallery.store_model("descriptor", "d", "1", {"a": np.ones(3)})
    arrays = {"first": np.zeros(4), "bad": np.array([None, 1]), "last": np.zeros(2)}
    with pytest.raises(ValueError, match=r"arrays\['bad'\] must not be an object array"):
        gallery.store_model("descriptor", "d", "2", arrays)
    assert (_count(gallery, "model"), _count(gallery, "model_array")) == (1, 1)
    assert gallery.active_model("descriptor").id == previous


def test_failure_inside_the_transaction_rolls_everything_back(gallery):
    """The database fails after the old model is deactivated and some arrays are written."""
    previous = gallery.store_model("descriptor", "d", "1", {"a": np.ones(3)})
    written = []

    def fail_on_second_array(mapper, connection, target):
        written.append(target.name)
        if len(written) == 2:
            raise RuntimeError("disk full (simulated)")

    sa.event.listen(ModelArray, "before_insert", fail_on_second_array)
    try:
        with pytest.raises(RuntimeError, match="disk full"):
            gallery.store_model(
                "descriptor", "d", "2", {"x": np.zeros(5), "y": np.zeros(6), "z": np.zeros(7)}
            )
    finally:
        sa.event.remove(ModelArray, "before_insert", fail_on_second_array)
    assert written[:1] == ["x"]
    assert (_count(gallery, "model"), _count(gallery, "model_array")) == (1, 1)
    stored = gallery.active_model("descriptor")
    assert stored.id == previous and stored.active and list(stored.arrays) == ["a"]


@dataclass
class _Face:
    normals: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray


def _faces(rng, n_people, n_sessions, g=16):
    """Aligned faces: a dome plus per-person bumps, a little per-session noise."""
    yy, xx = np.mgrid[0:g, 0:g] / (g - 1) * 2 - 1
    base = 30 * np.sqrt(np.clip(1.3 - xx**2 - yy**2, 0, None))
    centres = rng.uniform(-0.7, 0.7, (8, 2))
    basis = np.stack([np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 0.08) for cx, cy in centres])
    mask = xx**2 + yy**2 < 0.95
    faces, labels = [], []
    for p in range(n_people):
        coef = rng.normal(size=8) * 2.0
        albedo = 0.5 + 0.1 * rng.normal(size=(g, g))
        for _ in range(n_sessions):
            h = base + np.tensordot(coef + 0.2 * rng.normal(size=8), basis, 1)
            gy, gx = np.gradient(h, 2.0 / (g - 1) * 80)
            n = np.dstack([-gx, gy, np.ones_like(h)])  # y up = -row
            n /= np.linalg.norm(n, axis=2, keepdims=True)
            n[~mask] = np.nan
            a = np.where(mask, albedo * rng.uniform(0.8, 1.2), np.nan)
            faces.append(_Face(n, a, mask.copy()))
            labels.append(f"person-{p:02d}")
    return faces, np.array(labels)


def test_trained_descriptor_and_matcher_survive_the_gallery(gallery):
    rng = np.random.default_rng(5)
    faces, labels = _faces(rng, 8, 3)
    descriptor = NormalMapDescriptor(n_components=8).fit(faces, labels)
    state = descriptor.get_state()
    assert state["arrays"]["classes"].dtype.kind == "U"
    descriptor_id = gallery.store_model(
        "descriptor", "normals-pca-lda", state["version"], state["arrays"], meta=state["meta"]
    )
    X = descriptor.transform(faces)
    matcher = WithinScatterMatcher(groups=descriptor.feature_groups_).fit(X, labels)
    mstate = matcher.get_state()
    matcher_id = gallery.store_model(
        "matcher",
        "within_scatter",
        "1",
        mstate["arrays"],
        meta={"class": mstate["kind"], "params": mstate["params"]},
    )

    stored = gallery.active_model("descriptor")
    assert stored.id == descriptor_id
    again = NormalMapDescriptor.from_state(stored.state())
    np.testing.assert_array_equal(again.transform(faces), X)
    np.testing.assert_array_equal(again.classes_, descriptor.classes_)

    stored_matcher = gallery.active_model("matcher")
    assert stored_matcher.id == matcher_id
    rebuilt = WithinScatterMatcher.from_state(
        {
            "kind": stored_matcher.meta["class"],
            "params": dict(stored_matcher.meta["params"]),
            "arrays": dict(stored_matcher.arrays),
        }
    )
    np.testing.assert_array_equal(rebuilt.score(X[:4], X), matcher.score(X[:4], X))


def test_migration_0003_upgrades_and_downgrades(db_url, tmp_path):
    engine = make_engine(db_url)
    try:
        upgrade(engine, "0002")
        assert "model" not in sa.inspect(engine).get_table_names()
    finally:
        engine.dispose()
    with pytest.raises(SchemaVersionError, match="at schema revision '0002' but .* needs"):
        Gallery(db_url)
    engine = make_engine(db_url)
    try:
        assert upgrade(engine) == ("0002", head_revision())
        tables = set(sa.inspect(engine).get_table_names())
        assert {"model", "model_array", "subject", "capture_file"} <= tables
    finally:
        engine.dispose()
    with Gallery(db_url, data_dir=tmp_path) as g:
        model_id = g.store_model("descriptor", "d", "1", {"a": np.arange(3)})
        assert g.active_model("descriptor").id == model_id
    engine = make_engine(db_url)
    try:
        assert downgrade(engine, "0002")[1] == "0002"
        tables = set(sa.inspect(engine).get_table_names())
        assert "model" not in tables and "model_array" not in tables
        assert {"subject", "calibration", "capture_file"} <= tables
        assert upgrade(engine)[1] == head_revision()  # and up again
    finally:
        engine.dispose()
    with Gallery(db_url, data_dir=tmp_path) as g:
        assert g.models() == []


def test_booths_storing_and_activating_at_once_leave_one_active(gallery):
    """Several booths (threads, each with its own connection) train and activate at once."""
    from concurrent.futures import ThreadPoolExecutor

    first = gallery.store_model("descriptor", "d", "0", {"a": np.zeros(1)})
    booths = [
        Gallery(gallery.url.render_as_string(hide_password=False), data_dir=gallery.data_dir)
        for _ in range(4)
    ]
    try:

        def booth(i):
            g = booths[i]
            ids = [
                g.store_model("descriptor", "d", f"{i}.{k}", {"a": np.full(3, i)}) for k in range(3)
            ]
            g.activate_model(first if i % 2 else ids[0])
            return ids

        with ThreadPoolExecutor(len(booths)) as pool:
            stored = [m for ids in pool.map(booth, range(len(booths))) for m in ids]
    finally:
        for g in booths:
            g.close()
    infos = gallery.models("descriptor")
    assert {m.id for m in infos} == {first, *stored}
    assert sum(m.active for m in infos) == 1
    assert gallery.active_model("descriptor").id in {first, *stored}
