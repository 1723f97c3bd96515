"""Issue 17 at the booth's commands: a result the gallery cannot store is printed and kept
in the outbox, then replayed once; manifest enrolment tries every row and says what it
refused; frames of another size than the rig's are refused from their headers; NaN
calibration figures are refused; training checks its population before reconstructing."""

import csv
import json
import shutil
import sqlite3

import numpy as np
import pytest

from facebooth.cli._main import main

RIG = "photoface-default"


@pytest.fixture(scope="module")
def booth(tmp_path_factory):
    """6 synthetic people x 2 sessions; the shipped model; s0005 enrolled (session 0)."""
    root = tmp_path_factory.mktemp("hardening")
    data = root / "data"
    synth = ["synth", "--subjects", "6", "--sessions", "2", "--seed", "3", "--out", str(data)]
    assert main(synth) == 0
    rows = list(csv.DictReader((data / "manifest.csv").open()))
    _write_manifest(data / "train.csv", [r for r in rows if r["subject"] != "s0005"])
    db = str(root / "gallery.sqlite")
    sphere = str(data / "calibration" / "sphere")
    calibrate = ["calibrate", sphere, "--rig", RIG, "--store", "--db", db, "--table-size", "4000"]
    assert main([*calibrate, "--out", str(root / "cal")]) == 0
    assert main(["enroll", "--subject", "s0005", _walker(data, 5, 0), "--db", db]) == 0
    return root, data, db


def _walker(data, subject, session):
    return str(data / "walkers" / f"s{subject:04d}" / f"session{session}")


def _write_manifest(path, rows):
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["subject", "session", "path"], extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


@pytest.fixture
def locked_gallery(booth, monkeypatch):
    """The gallery with another connection holding its write lock; booths wait 0.3 s only."""
    import facebooth.booth._booth as booth_module
    from gallery_db import Gallery

    monkeypatch.setattr(
        booth_module,
        "open_gallery",
        lambda url=None, create=False, migrate=False: Gallery(url, busy_timeout=0.3),
    )
    other = sqlite3.connect(booth[2], isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    yield other
    other.rollback()
    other.close()


def _events(db, kind):
    from gallery_db import Gallery

    with Gallery(db) as g:
        return g.events(kind=kind, limit=None)


def test_identify_result_is_printed_kept_and_replayed_once(
    booth, locked_gallery, capsys, tmp_path, monkeypatch
):
    root, data, db = booth
    monkeypatch.chdir(tmp_path)  # the default outbox, ./facebooth-outbox
    before = len(_events(db, "identify"))
    capsys.readouterr()
    assert main(["identify", _walker(data, 5, 1), "--db", db, "--json"]) == 1
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["decision"] in ("known", "unknown") and out["candidates"]
    assert out["event_id"] is None and out["exit_code"] == 1
    assert captured.err.count("\n") == 1 and "busy" in captured.err
    assert "SELECT" not in captured.err and "INSERT" not in captured.err
    kept = list((tmp_path / "facebooth-outbox").glob("*.json"))
    assert [str(p) for p in kept] == [out["outbox"]]
    assert kept[0].stat().st_mode & 0o777 == 0o600
    doc = json.loads(kept[0].read_text())
    assert doc["event"]["candidates"] == [[c["subject"], c["score"]] for c in out["candidates"]]
    assert kept[0].name == f"{doc['event']['capture_hash']}-{doc['attempt_id']}.json"
    locked_gallery.rollback()  # the gallery is back

    assert main(["outbox", "replay", "--db", db, "--json"]) == 0
    replay = json.loads(capsys.readouterr().out)
    assert len(replay["stored"]) == 1 and not replay["refused"] and replay["error"] is None
    assert not list((tmp_path / "facebooth-outbox").glob("*.json"))
    events = _events(db, "identify")
    assert len(events) == before + 1
    stored = next(e for e in events if e.id == replay["stored"][0]["event_id"])
    assert stored.capture_hash == doc["event"]["capture_hash"]
    assert [(c.subject, c.score) for c in stored.candidates] == [
        (c["subject"], c["score"]) for c in out["candidates"]
    ]
    assert main(["outbox", "replay", "--db", db, "--json"]) == 0  # nothing twice
    assert json.loads(capsys.readouterr().out)["stored"] == []
    assert len(_events(db, "identify")) == before + 1


def test_verify_result_is_printed_and_kept(booth, locked_gallery, capsys, tmp_path, monkeypatch):
    root, data, db = booth
    box = tmp_path / "box"
    capsys.readouterr()
    verify = ["verify", "--subject", "s0005", _walker(data, 5, 1), "--db", db, "--outbox", str(box)]
    assert main(verify) == 1
    captured = capsys.readouterr()
    assert captured.out.startswith(("accept: s0005 score", "reject: s0005 score"))
    assert "kept in" in captured.err and captured.err.count("\n") == 1
    (kept,) = box.glob("*.json")
    assert json.loads(kept.read_text())["event"]["subject_id"] == "s0005"
    locked_gallery.rollback()
    before = len(_events(db, "verify"))
    assert main(["outbox", "replay", "--db", db, "--outbox", str(box)]) == 0
    assert "stored 1 kept results" in capsys.readouterr().out
    assert len(_events(db, "verify")) == before + 1 and not list(box.glob("*.json"))


def test_replay_after_a_stop_between_commit_and_removal_stores_nothing_twice(booth, tmp_path):
    """A ``*.storing`` file whose event is in the gallery is removed, not stored again."""
    from facebooth.booth._outbox import keep_result, read_outbox, replay_outbox
    from gallery_db import Gallery

    root, data, db = booth
    event = {
        "kind": "identify",
        "candidates": [["s0005", 0.5]],
        "decision": "known",
        "threshold": 0.4,
        "capture_hash": "ab" * 32,
        "booth_id": "b1",
        "rig": RIG,
        "template_kind": "normals",
        "template_version": "v1",
        "occurred_at": "2024-01-02T03:04:05.123456+00:00",
    }
    path = keep_result(tmp_path, event, {"decision": "known"})
    with Gallery(db) as g:
        first = replay_outbox(g, tmp_path)
        assert len(first.stored) == 1 and not path.exists()
        # as if a replay had claimed it, committed and stopped before removing it
        claimed = path.with_suffix(".storing")
        keep_doc = {
            "format": "facebooth-outbox",
            "version": 1,
            "attempt_id": path.stem.split("-")[1],
            "kind": "identify",
            "event": event,
            "result": {},
        }
        claimed.write_text(json.dumps(keep_doc))
        assert read_outbox(tmp_path)[0][0].claimed
        n = len(g.events(kind="identify", limit=None))
        second = replay_outbox(g, tmp_path)
        assert second.stored == [] and len(second.already_stored) == 1
        assert second.already_stored[0]["event_id"] == first.stored[0]["event_id"]
        assert len(g.events(kind="identify", limit=None)) == n and not claimed.exists()


def test_manifest_enrolment_tries_every_row_and_summarises(booth, capsys):
    root, data, db = booth
    manifest = data / "hardening_enrol.csv"
    rows = [
        {"subject": "m_first", "session": "1", "path": "walkers/s0005/session1"},
        {"subject": "m_ghost", "session": "0", "path": "walkers/nobody/session0"},
        {"subject": "m_after", "session": "0", "path": "walkers/s0004/session0"},
    ]
    _write_manifest(manifest, rows)
    capsys.readouterr()
    assert main(["enroll", "--manifest", str(manifest), "--db", db, "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert [e["subject"] for e in out["enrolled"]] == ["m_first", "m_after"]
    assert [r["subject"] for r in out["refused"]] == ["m_ghost"]
    assert "not found" in out["refused"][0]["reason"]
    assert main(["gallery", "show", "m_after", "--db", db]) == 0
    assert main(["gallery", "show", "m_ghost", "--db", db]) == 1
    # The human summary names each refusal with its reason.
    _write_manifest(manifest, rows[1:2])
    capsys.readouterr()
    assert main(["enroll", "--manifest", str(manifest), "--db", db]) == 1
    text = capsys.readouterr().out
    assert "enrolled 0 of 1 subjects; 1 refused" in text and "m_ghost: " in text


def test_manifest_rows_outside_need_allow_outside(booth, capsys, tmp_path):
    root, data, db = booth
    manifest = tmp_path / "enrol.csv"
    # s0005 is enrolled already: an accepted row is refused by the enrolment, not read
    _write_manifest(manifest, [{"subject": "s0005", "session": "1", "path": _walker(data, 5, 1)}])
    capsys.readouterr()
    assert main(["enroll", "--manifest", str(manifest), "--db", db]) == 1
    err = capsys.readouterr().err
    assert "outside" in err and err.count("\n") == 1
    enroll = ["enroll", "--manifest", str(manifest), "--db", db, "--json"]
    assert main([*enroll, "--allow-outside", str(data)]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["enrolled"] == [] and "already enrolled" in out["refused"][0]["reason"]
    assert main(["enroll", "--subject", "x", _walker(data, 5, 1), "--allow-outside", "."]) == 2


def _smaller_copy(src, dst):
    """The frame set at ``src`` with every image 8 rows shorter, at ``dst``."""
    from capture import load_frameset, save_frameset

    fs = load_frameset(src)
    dark = None if fs.dark is None else fs.dark[:-8]
    save_frameset(fs.replace(frames=np.ascontiguousarray(fs.frames[:, :-8]), dark=dark), dst)
    return dst


def test_frames_of_another_size_than_the_rig_are_refused_by_header(booth, tmp_path, capsys):
    import capture._io
    from facebooth.booth import Booth

    root, data, db = booth
    small = _smaller_copy(_walker(data, 5, 1), tmp_path / "small")
    sphere = _smaller_copy(data / "calibration" / "sphere", tmp_path / "sphere")
    n_failed = len(_events(db, "failed_capture"))
    decode = capture._io._decode
    try:
        capture._io._decode = _refuse_decode
        with Booth(db) as b, pytest.raises(ValueError, match=f"rig '{RIG}' takes"):
            b.reconstruct(small)
        capsys.readouterr()
        assert main(["identify", str(small), "--db", db]) == 1
        assert f"rig '{RIG}' takes" in capsys.readouterr().err
        cal = ["calibrate", str(sphere), "--rig", RIG, "--out", str(tmp_path / "c")]
        assert main(cal) == 1
        assert f"rig '{RIG}' takes" in capsys.readouterr().err
        recon = ["reconstruct", str(small), "--calibration", str(root / "cal"), "--rig", RIG]
        assert main([*recon, "--out", str(tmp_path / "r")]) == 1
        assert f"rig '{RIG}' takes" in capsys.readouterr().err
    finally:
        capture._io._decode = decode
    assert len(_events(db, "failed_capture")) == n_failed
    assert not (tmp_path / "c").exists() and not (tmp_path / "r").exists()


def _refuse_decode(*args, **kwargs):
    raise AssertionError("an image was decoded")


def test_nan_calibration_figures_are_refused(booth, tmp_path, capsys):
    from facebooth.booth import Booth
    from facebooth.booth._calibration_io import load_calibration, save_calibration
    from gallery_db import Gallery

    root, data, db = booth
    good = load_calibration(root / "cal")
    bad_dir = tmp_path / "nan_cal"
    shutil.copytree(root / "cal", bad_dir, ignore=shutil.ignore_patterns("virtual"))
    meta = json.loads((bad_dir / "calibration.json").read_text())
    meta["residuals"][1] = float("nan")
    (bad_dir / "calibration.json").write_text(json.dumps(meta))  # NaN, as json writes it
    with pytest.raises(ValueError, match=r"residuals\[1\] \(light 'L2'\) is nan"):
        load_calibration(bad_dir)
    capsys.readouterr()
    recon = ["reconstruct", _walker(data, 5, 1), "--calibration", str(bad_dir)]
    assert main([*recon, "--out", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert "residuals[1]" in err and str(bad_dir) in err and err.count("\n") == 1

    bad = load_calibration(root / "cal")
    bad.residuals[2] = np.inf
    with Gallery(db) as g:
        n = len(g.calibrations(RIG))
    with Booth(db, need_models=False) as b, pytest.raises(ValueError, match=r"residuals\[2\]"):
        b.store_calibration(bad)
    with pytest.raises(ValueError, match=r"residuals\[2\]"):
        save_calibration(bad, tmp_path / "never")
    assert not (tmp_path / "never").exists()
    with Gallery(db) as g:
        assert len(g.calibrations(RIG)) == n
    assert good.residuals.shape == (4,)


def test_train_checks_its_population_before_reconstructing(booth, capsys, monkeypatch):
    from facebooth.booth import Booth

    root, data, db = booth
    rows = [
        {"subject": f"t{p}", "session": str(s), "path": f"walkers/s000{p}/session{s}"}
        for p in range(3)
        for s in range(2)
    ]
    manifest = data / "hardening_train.csv"
    _write_manifest(manifest, rows)

    def no_reconstruction(*args, **kwargs):
        raise AssertionError("a frame set was reconstructed")

    monkeypatch.setattr(Booth, "reconstruct", no_reconstruction)
    capsys.readouterr()
    assert main(["train", "--manifest", str(manifest), "--db", db]) == 1
    err = capsys.readouterr().err
    assert "at least 10 people" in err and "got 3 people" in err
