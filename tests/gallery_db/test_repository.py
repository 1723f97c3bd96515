"""The repository API on SQLite and PostgreSQL (see conftest.py)."""

from __future__ import annotations

import datetime as dt

import numpy as np
import pytest

from gallery_db import (
    CaptureData,
    DuplicateCaptureError,
    DuplicateSubjectError,
    GalleryError,
    NotFoundError,
    TemplateData,
    TemplateShapeError,
    UnknownSubjectError,
)
from tests.gallery_db._helpers import DIMS, KIND, VERSION, capture, vector


def test_enroll_and_read_back(gallery):
    rng = np.random.default_rng(0)
    t0 = dt.datetime(2026, 3, 1, 12, 0, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    cap = capture(
        rng,
        "alice-0",
        session="0",
        booth_id="lobby",
        captured_at=t0,
        quality={"residual": np.float32(0.25), "coverage": 0.9, "sharpness": float("nan")},
        source_path="/inbox/alice-0",
    )
    result = gallery.enroll("alice", [cap, capture(rng, "alice-1", session="1")], name="Alice A.")
    assert result.subject_id == "alice"
    assert len(result.capture_ids) == 2 and len(result.template_ids) == 2

    info = gallery.subject("alice")
    assert (info.name, info.n_captures, info.n_templates) == ("Alice A.", 2, 2)
    assert info.consent_at.tzinfo is not None
    assert gallery.has_subject("alice") and not gallery.has_subject("bob")

    caps = gallery.captures("alice")
    assert [c.session for c in caps] == ["0", "1"]
    first = caps[0]
    assert first.captured_at == t0  # same instant, returned in UTC
    assert first.captured_at.utcoffset() == dt.timedelta(0)
    assert first.booth_id == "lobby" and first.rig == "rig-a"
    assert first.quality == {"residual": 0.25, "coverage": 0.9, "sharpness": None}
    assert first.source_path == "/inbox/alice-0"
    assert first.templates[0].kind == KIND and first.templates[0].shape == (DIMS,)
    assert gallery.find_capture(cap.content_hash).id == first.id
    assert gallery.find_capture("0" * 64) is None
    assert gallery.capture(first.id).subject_id == "alice"


def test_template_bytes_round_trip_bit_for_bit(gallery):
    rng = np.random.default_rng(1)
    bits = rng.integers(0, 2**32, size=512, dtype=np.uint64).astype(np.uint32)
    values = bits.view(np.float32).copy()
    values[~np.isfinite(values)] = 1.0  # templates are finite; keep every other bit pattern
    values[:4] = [-0.0, np.float32(1e-45), np.finfo(np.float32).max, np.finfo(np.float32).tiny]
    big_endian = values.astype(">f4")  # byte order of the input must not matter
    matrix = rng.standard_normal((8, 5)).astype(np.float32)
    gallery.enroll(
        "s1",
        [
            capture(
                rng,
                "s1",
                templates=[
                    TemplateData("bits", "v1", big_endian),
                    TemplateData("cone", "v1", np.asfortranarray(matrix)),
                ],
            )
        ],
    )
    stored = gallery.template_matrix("bits", "v1")
    assert stored.matrix.dtype == np.float32 and stored.matrix.shape == (1, 512)
    np.testing.assert_array_equal(stored.matrix[0].view(np.uint32), values.view(np.uint32))
    (cone,) = gallery.templates("cone", "v1", subject_id="s1")
    assert cone.data.shape == (8, 5) and cone.data.dtype == np.float32
    np.testing.assert_array_equal(cone.data.view(np.uint32), matrix.view(np.uint32))


def test_template_matrix_for_matching(gallery):
    rng = np.random.default_rng(2)
    expected = {}
    for name in ("carol", "bob", "dave"):
        caps = [capture(rng, f"{name}-{k}") for k in range(2)]
        gallery.enroll(name, caps)
        expected[name] = [c.templates[0].data for c in caps]
    # another kind and version must not leak in
    gallery.add_captures(
        "bob", [capture(rng, "bob-v2", templates=[TemplateData(KIND, "v2", vector(rng, 3))])]
    )
    tm = gallery.template_matrix(KIND, VERSION)
    assert tm.matrix.shape == (6, DIMS) and len(tm) == 6
    assert sorted(set(tm.subject_ids.tolist())) == ["bob", "carol", "dave"]
    for name, rows in expected.items():
        np.testing.assert_array_equal(tm.matrix[tm.subject_ids == name], np.stack(rows))
    assert len(np.unique(tm.capture_ids)) == 6 and len(np.unique(tm.template_ids)) == 6
    only = gallery.template_matrix(KIND, VERSION, subject_ids=["dave"])
    np.testing.assert_array_equal(only.matrix, np.stack(expected["dave"]))
    with pytest.raises(UnknownSubjectError, match="no subject 'zed'"):
        gallery.template_matrix(KIND, VERSION, subject_ids=["zed"])
    empty = gallery.template_matrix(KIND, "never")
    assert empty.matrix.shape == (0, 0) and len(empty.subject_ids) == 0
    assert (KIND, "v2", (3,), 1) in gallery.template_kinds()
    with pytest.raises(TemplateShapeError, match="matrices"):
        gallery.add_captures(
            "bob",
            [
                capture(
                    rng, "m", templates=[TemplateData("cone", "v1", np.ones((2, 2), np.float32))]
                )
            ],
        )
        gallery.template_matrix("cone", "v1")


def test_subject_listing(gallery):
    rng = np.random.default_rng(3)
    for name in ("b", "a", "c"):
        gallery.enroll(name, [capture(rng, name)])
    gallery.add_captures("a", [capture(rng, "a2", templates=[])])
    listing = gallery.subjects()
    assert [s.subject_id for s in listing] == ["a", "b", "c"]
    assert [(s.n_captures, s.n_templates) for s in listing] == [(2, 1), (1, 1), (1, 1)]
    assert [s.subject_id for s in gallery.subjects(limit=1, offset=1)] == ["b"]
    assert gallery.count_subjects() == 3


def test_duplicate_and_unknown_subjects(gallery):
    rng = np.random.default_rng(4)
    gallery.enroll("x", [capture(rng, "x")])
    with pytest.raises(DuplicateSubjectError, match="subject 'x' is already enrolled"):
        gallery.enroll("x", [capture(rng, "x-again")])
    with pytest.raises(UnknownSubjectError, match="no subject 'nobody' in the gallery"):
        gallery.subject("nobody")
    with pytest.raises(UnknownSubjectError, match="no subject 'nobody'"):
        gallery.add_captures("nobody", [capture(rng, "n")])
    with pytest.raises(UnknownSubjectError, match="no subject 'nobody'"):
        gallery.delete_subject("nobody")
    with pytest.raises(DuplicateCaptureError, match=r"already stored \(subject 'x'\)"):
        gallery.enroll("y", [capture(rng, "x")])
    assert not gallery.has_subject("y")


def test_input_checks(gallery):
    rng = np.random.default_rng(5)
    with pytest.raises(ValueError, match="template data must be float32 .*got float64"):
        TemplateData(KIND, VERSION, np.zeros(4))
    with pytest.raises(ValueError, match="template data must be finite; it holds 1 NaN"):
        TemplateData(KIND, VERSION, np.array([1, np.nan], np.float32))
    with pytest.raises(ValueError, match="non-empty 1-D or 2-D"):
        TemplateData(KIND, VERSION, np.zeros((2, 2, 2), np.float32))
    with pytest.raises(ValueError, match="kind must start with a letter"):
        TemplateData("bad kind", VERSION, np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="captured_at must be timezone-aware"):
        capture(rng, "t", captured_at=dt.datetime(2026, 1, 1))
    with pytest.raises(ValueError, match="captures must hold at least one"):
        gallery.enroll("z", [])
    with pytest.raises(ValueError, match="subject_id must be 1 to 128 printable"):
        gallery.enroll("  ", [capture(rng, "z")])
    with pytest.raises(ValueError, match="distinct content hashes"):
        gallery.enroll("z", [capture(rng, "same"), capture(rng, "same")])
    assert gallery.count_subjects() == 0


def test_enrolment_is_atomic(gallery, monkeypatch):
    """A failure at any step of an enrolment leaves nothing behind."""
    rng = np.random.default_rng(6)
    gallery.enroll("first", [capture(rng, "first")])  # fixes the template shape (DIMS,)
    cal = gallery.store_calibration("rig-a", 4, {"c": np.ones((3, 15))})
    before = gallery.stats()

    good = capture(rng, "ok-0", calibration_id=cal)
    bad_shape = capture(rng, "bad", templates=[TemplateData(KIND, VERSION, vector(rng, DIMS + 1))])
    with pytest.raises(TemplateShapeError, match=r"have shape \(16,\); got \(17,\)"):
        gallery.enroll("victim", [good, bad_shape])

    with pytest.raises(NotFoundError, match="no calibration 999"):
        gallery.enroll("victim", [good, capture(rng, "c", calibration_id=999)])
    other = gallery.store_calibration("rig-b", 4, {"c": np.ones((3, 15))})
    with pytest.raises(GalleryError, match="is for rig 'rig-b', not for the capture's rig 'rig-a'"):
        gallery.enroll("victim", [good, capture(rng, "d", calibration_id=other)])
    with pytest.raises(DuplicateCaptureError):
        gallery.enroll("victim", [good, capture(rng, "first")])

    # a failure injected in the last step (the second capture's templates)
    calls = {"n": 0}
    original = type(gallery)._insert_templates

    def failing(self, s, cap, *rest):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OSError("disk full (injected)")
        return original(self, s, cap, *rest)

    monkeypatch.setattr(type(gallery), "_insert_templates", failing)
    with pytest.raises(OSError, match="injected"):
        gallery.enroll("victim", [good, capture(rng, "ok-1")])
    monkeypatch.undo()

    after = gallery.stats()
    assert not gallery.has_subject("victim")
    assert (after.subjects, after.captures, dict(after.templates)) == (
        before.subjects,
        before.captures,
        dict(before.templates),
    )
    assert gallery.find_capture(good.content_hash) is None
    # and the same enrolment then succeeds
    assert len(gallery.enroll("victim", [good, capture(rng, "ok-1")]).capture_ids) == 2


def test_add_and_delete_templates(gallery):
    rng = np.random.default_rng(7)
    cid = gallery.enroll("s", [capture(rng, "s")]).capture_ids[0]
    new = vector(rng, 4)
    (tid,) = gallery.add_templates(cid, [TemplateData(KIND, "v9", new)])
    (stored,) = gallery.templates(KIND, "v9")
    assert stored.id == tid and stored.subject_id == "s" and stored.capture_id == cid
    np.testing.assert_array_equal(stored.data, new)
    assert gallery.delete_templates(KIND, "v9") == 1
    assert gallery.templates(KIND, "v9") == []
    with pytest.raises(NotFoundError, match="no capture 12345"):
        gallery.add_templates(12345, [TemplateData(KIND, "v9", new)])


def test_calibrations(gallery):
    rng = np.random.default_rng(8)
    arrays = {
        "coefficients": rng.standard_normal((6, 28)),
        "table_normals": rng.standard_normal((100, 3)).astype(np.float32),
        "light_ids": np.arange(6, dtype=">i4"),
        "valid": rng.random(100) > 0.5,
    }
    first = gallery.store_calibration("rig-a", 6, arrays, meta={"residual": 0.01})
    stored = gallery.active_calibration("rig-a")
    assert stored.id == first and stored.degree == 6 and stored.active
    assert stored.meta == {"residual": 0.01}
    for name, value in arrays.items():
        assert stored.arrays[name].dtype == value.dtype.newbyteorder("=")
        assert stored.arrays[name].shape == value.shape
        np.testing.assert_array_equal(stored.arrays[name], value)
    assert stored.arrays["coefficients"].tobytes() == arrays["coefficients"].tobytes()

    second = gallery.store_calibration("rig-a", 4, {"c": np.zeros(3)})
    gallery.store_calibration("rig-b", 4, {"c": np.zeros(3)})
    assert gallery.active_calibration("rig-a").id == second
    assert not gallery.calibration(first).active
    gallery.activate_calibration(first)
    assert gallery.active_calibration("rig-a").id == first
    assert gallery.active_calibration("rig-b").rig == "rig-b"
    inactive = gallery.store_calibration("rig-a", 4, {"c": np.zeros(3)}, activate=False)
    assert gallery.active_calibration("rig-a").id == first
    infos = gallery.calibrations("rig-a")
    assert {c.id for c in infos} == {first, second, inactive}
    assert [c.id for c in infos if c.active] == [first]
    assert dict(next(c for c in infos if c.id == first).array_shapes)["table_normals"] == (100, 3)

    with pytest.raises(NotFoundError, match="rig 'rig-z' has no active calibration"):
        gallery.active_calibration("rig-z")
    with pytest.raises(NotFoundError, match="no calibration 777"):
        gallery.activate_calibration(777)
    with pytest.raises(ValueError, match="arrays\\['x'\\] must be a numpy array"):
        gallery.store_calibration("rig-a", 4, {"x": [1, 2]})
    with pytest.raises(ValueError, match="meta must be JSON-serialisable"):
        gallery.store_calibration("rig-a", 4, {"c": np.zeros(3)}, meta={"bad": float("nan")})


def test_events(gallery):
    rng = np.random.default_rng(9)
    for name in ("p", "q"):
        gallery.enroll(name, [capture(rng, name)])
    t = dt.datetime(2026, 5, 1, tzinfo=dt.UTC)
    ident = gallery.record_identification(
        [("q", 0.91), ("p", np.float64(0.42))],
        decision="known",
        threshold=0.8,
        capture_hash="h1",
        booth_id="lobby",
        rig="rig-a",
        template_kind=KIND,
        template_version=VERSION,
        occurred_at=t,
    )
    verify = gallery.record_verification(
        "p",
        0.3,
        decision="reject",
        threshold=0.8,
        capture_hash="h2",
        occurred_at=t + dt.timedelta(1),
    )
    failed = gallery.record_failed_capture(
        "too dark: median 0.4% of full scale",
        stage="ambient",
        capture_hash="h3",
        source_path="/inbox/x",
        subject_id="stranger",  # not enrolled: not stored
        occurred_at=t + dt.timedelta(2),
    )
    e = gallery.event(ident)
    assert e.kind == "identify" and e.decision == "known" and e.threshold == 0.8
    assert [(c.rank, c.subject, c.score) for c in e.candidates] == [
        (1, "q", 0.91),
        (2, "p", 0.42),
    ]
    assert (e.booth_id, e.rig, e.template_kind, e.capture_hash) == ("lobby", "rig-a", KIND, "h1")
    assert e.occurred_at == t
    v = gallery.event(verify)
    assert (v.kind, v.subject_id, v.score, v.decision) == ("verify", "p", 0.3, "reject")
    f = gallery.event(failed)
    assert (f.kind, f.decision, f.stage, f.subject_id) == (
        "failed_capture",
        "refused",
        "ambient",
        None,
    )
    assert f.reason.startswith("too dark")
    assert [x.id for x in gallery.events()] == [failed, verify, ident]
    assert [x.id for x in gallery.events(kind="verify")] == [verify]
    assert [x.id for x in gallery.events(subject_id="p")] == [verify, ident]
    assert [x.id for x in gallery.events(limit=1)] == [failed]
    assert gallery.stats().events == {"failed_capture": 1, "identify": 1, "verify": 1}

    with pytest.raises(ValueError, match="decision must be one of 'known', 'unknown'; got 'maybe'"):
        gallery.record_identification([], decision="maybe", threshold=None)
    with pytest.raises(UnknownSubjectError, match="no subject 'ghost'"):
        gallery.record_identification([("ghost", 1.0)], decision="known", threshold=0.5)
    with pytest.raises(UnknownSubjectError, match="no subject 'ghost'"):
        gallery.record_verification("ghost", 1.0, decision="accept", threshold=0.5)
    with pytest.raises(ValueError, match="candidate score must be finite"):
        gallery.record_identification([("p", float("inf"))], decision="known", threshold=0.5)
    with pytest.raises(NotFoundError, match="no event 4242"):
        gallery.event(4242)
    assert len(gallery.events(limit=None)) == 3  # the refused calls stored nothing


def test_settings_and_thresholds(gallery):
    with pytest.raises(NotFoundError, match="no threshold stored for templates of kind 'normals'"):
        gallery.threshold(KIND, VERSION)
    gallery.set_threshold(KIND, VERSION, 0.73, target_fmr=0.01)
    th = gallery.threshold(KIND, VERSION)
    assert (th.value, th.target_fmr) == (0.73, 0.01)
    gallery.set_threshold(KIND, VERSION, 0.75)
    assert gallery.threshold(KIND, VERSION).value == 0.75
    with pytest.raises(NotFoundError, match="no descriptor version set"):
        gallery.descriptor_version(KIND)
    gallery.set_descriptor_version(KIND, VERSION)
    assert gallery.descriptor_version(KIND) == VERSION
    gallery.set_setting("booth.top_k", {"k": 5})
    assert gallery.setting("booth.top_k") == {"k": 5}
    assert gallery.setting("nothing", default=None) is None
    with pytest.raises(NotFoundError, match="no setting 'nothing'"):
        gallery.setting("nothing")
    assert set(gallery.settings()) == {
        "booth.top_k",
        f"descriptor_version:{KIND}",
        f"threshold:{KIND}:{VERSION}",
    }
    with pytest.raises(ValueError, match="target_fmr must be in"):
        gallery.set_threshold(KIND, VERSION, 0.7, target_fmr=2.0)


def test_stats(gallery):
    rng = np.random.default_rng(10)
    gallery.enroll("a", [capture(rng, "a0"), capture(rng, "a1")])
    gallery.store_calibration("rig-a", 6, {"c": np.zeros(3)})
    st = gallery.stats()
    assert (st.subjects, st.captures, st.calibrations) == (1, 2, 1)
    assert dict(st.templates) == {f"{KIND}:{VERSION}": {"shape": [DIMS], "count": 2}}
    assert list(st.active_calibrations) == ["rig-a"]
    assert st.backend == gallery.backend and st.schema_revision == gallery.schema_revision


def test_capture_data_checks_files_role(tmp_path):
    with pytest.raises(ValueError, match="files role must start"):
        CaptureData("h", "rig", files={"bad role": tmp_path / "x"})
