"""The operator's workflow: the exit codes of identify and verify, ``facebooth doctor``, and
galleries at an older schema met by the commands.

The booth is the synthetic one (two still walkers rendered, the rig calibrated from the
rendered sphere, every probe through the real pipeline). As in test_watch.py, the
descriptor's training population is made from the two reconstructions, so that the fixture
takes seconds; the threshold is then set halfway between the stranger's score and the
enrolled capture's own score (measured here), so that the decisions are known.
"""

import dataclasses
import json
import os
import re
import shutil

import numpy as np
import pytest

from facebooth._errors import (
    EXIT_FAILURE,
    EXIT_FAILURE_TO_ACQUIRE,
    EXIT_MATCH,
    EXIT_NO_MATCH,
    EXIT_USAGE,
)
from facebooth.booth import Booth
from facebooth.cli._main import main

RIG = "photoface-default"


def _walker(root, subject, session=0):
    return str(root / "data" / "walkers" / f"s{subject:04d}" / f"session{session}")


@pytest.fixture(scope="module")
def booth_root(tmp_path_factory):
    """``calibrated.sqlite`` (a calibration only) and ``gallery.sqlite`` (also models, a
    threshold between the two walkers, s0000 enrolled); a dark frame set ``dark``."""
    from capture import load_frameset, save_frameset
    from facebooth.booth import _services

    root = tmp_path_factory.mktemp("workflow")
    synth = ["synth", "--subjects", "2", "--sessions", "1", "--seed", "11", "--no-motion"]
    assert main([*synth, "--out", str(root / "data")]) == 0
    db = str(root / "gallery.sqlite")
    sphere = str(root / "data" / "calibration" / "sphere")
    calibrate = ["calibrate", sphere, "--rig", RIG, "--store", "--table-size", "1000"]
    assert main([*calibrate, "--db", db]) == 0
    _copy(db, root / "calibrated.sqlite")
    with Booth(db, need_models=False) as booth:
        captures = [booth.reconstruct(_walker(root, s), align=True) for s in (0, 1)]
        faces = [c.aligned for c in captures]
        rng = np.random.default_rng(0)
        population, labels = [], []
        for person in range(8):
            offset = rng.normal(0.0, 0.05, 3)
            for _ in range(3):
                base = faces[person % 2].normals
                n = base + offset + rng.normal(0.0, 0.02, base.shape)
                n = n / np.linalg.norm(n, axis=-1, keepdims=True)
                population.append(dataclasses.replace(faces[person % 2], normals=n))
                labels.append(f"t{person}")
        models = _services.train_models(
            population, labels, matcher="cosine", holdout=0.25, require_support=False
        )
        models = _services.store_models(booth.gallery, models)
        vectors = [
            _services.face_vector(c.reconstruction, models, aligned=c.aligned) for c in captures
        ]
        c = captures[0]
        data = _services.capture_data(
            c.frameset, c.reconstruction, vectors[0], models, calibration_id=booth.calibration[1]
        )
        booth.gallery.enroll("s0000", [data])
        own, stranger = (
            float(models.matcher.score(v[None], vectors[0][None])[0, 0]) for v in vectors
        )
        assert stranger < own  # else the two walkers could not be told apart at all
        booth.gallery.set_threshold(
            _services.TEMPLATE_KIND,
            models.template_version,
            (own + stranger) / 2,
            target_fmr=models.target_fmr,
        )
    fs = load_frameset(_walker(root, 1))
    lights_off = fs.replace(frames=np.repeat(fs.dark[None] + 0.001, fs.n_lights, axis=0))
    save_frameset(lights_off, root / "dark")
    return root


def _copy(src, dst):
    for suffix in ("", "-wal", "-shm"):
        if os.path.exists(f"{src}{suffix}"):
            shutil.copy(f"{src}{suffix}", f"{dst}{suffix}")
    return str(dst)


@pytest.fixture
def db(booth_root, tmp_path):
    """A copy of the fixture's gallery for one test (its events are the test's own)."""
    return _copy(booth_root / "gallery.sqlite", tmp_path / "gallery.sqlite")


def _run(capsys, argv):
    capsys.readouterr()
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


# -- exit codes ------------------------------------------------------------------------------
def test_identify_exit_codes_tell_known_and_unknown(booth_root, db, capsys):
    code, out, _ = _run(capsys, ["identify", _walker(booth_root, 0), "--db", db, "--json"])
    result = json.loads(out)
    assert (code, result["decision"], result["exit_code"]) == (EXIT_MATCH, "known", EXIT_MATCH)
    assert result["candidates"][0]["subject"] == "s0000"
    code, out, _ = _run(capsys, ["identify", _walker(booth_root, 1), "--db", db, "--json"])
    result = json.loads(out)
    assert (code, result["decision"], result["exit_code"]) == (EXIT_NO_MATCH, "unknown", code)
    from gallery_db import Gallery

    with Gallery(db) as g:  # both decisions are stored as events
        assert len(g.events(kind="identify", limit=None)) == 2


def test_a_refused_capture_exits_with_failure_to_acquire(booth_root, db, capsys):
    code, out, err = _run(capsys, ["identify", str(booth_root / "dark"), "--db", db, "--json"])
    result = json.loads(out)
    assert code == EXIT_FAILURE_TO_ACQUIRE == result["exit_code"]
    assert result["decision"] == "failure_to_acquire" and result["stage"] == "ambient"
    assert err.count("\n") == 1 and "capture refused" in err and "too dark" in err
    dark = ["verify", "--subject", "s0000", str(booth_root / "dark"), "--db", db]
    assert main(dark) == EXIT_FAILURE_TO_ACQUIRE
    # a subject that is not enrolled is a failure, not a rejection
    assert main(["verify", "--subject", "nobody", _walker(booth_root, 1), "--db", db]) == 1
    from gallery_db import Gallery

    with Gallery(db) as g:  # the refusals are stored as events
        assert len(g.events(kind="failed_capture", limit=None)) == 2


def test_verify_exit_codes_tell_accepted_and_rejected(booth_root, db, capsys):
    genuine = ["verify", "--subject", "s0000", _walker(booth_root, 0), "--db", db, "--json"]
    code, out, _ = _run(capsys, genuine)
    assert (code, json.loads(out)["decision"]) == (EXIT_MATCH, "accept")
    impostor = ["verify", "--subject", "s0000", _walker(booth_root, 1), "--db", db, "--json"]
    code, out, _ = _run(capsys, impostor)
    result = json.loads(out)
    assert (code, result["decision"], result["exit_code"]) == (EXIT_NO_MATCH, "reject", code)


def test_the_help_lists_every_exit_code(capsys):
    for command in ("identify", "verify"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        listed = {int(n) for n in re.findall(r"(?:exit codes:|;) (\d+) ", text)}
        expected = {EXIT_MATCH, EXIT_NO_MATCH, EXIT_FAILURE_TO_ACQUIRE, EXIT_FAILURE, EXIT_USAGE}
        assert listed == expected and len(expected) == 5


# -- doctor ----------------------------------------------------------------------------------
def _doctor(capsys, db, *extra):
    code, out, err = _run(capsys, ["doctor", "--db", db, "--rig", RIG, "--json", *extra])
    report = json.loads(out)
    assert report["exit_code"] == code and err == ""
    return code, report, {c["name"]: c for c in report["checks"]}


def test_doctor_on_a_fresh_gallery_names_calibrate_store(tmp_path, capsys):
    db = str(tmp_path / "fresh.sqlite")
    assert main(["db", "upgrade", "--db", db]) == 0
    code, report, checks = _doctor(capsys, db)
    assert code == 1 and not report["can_identify"]
    assert checks["schema"]["status"] == "OK" and checks["key"]["status"] == "OK"
    calibration = checks["calibration"]
    assert calibration["status"] == "MISSING"
    assert calibration["todo"].startswith(f"facebooth calibrate SPHERE_FRAMESET --rig {RIG} ")
    assert "--store" in calibration["todo"] and db in calibration["todo"]
    # no models of its own: the shipped one, with the support of its threshold
    assert checks["descriptor"]["status"] == "OK" and "shipped" in checks["descriptor"]["detail"]
    assert checks["threshold"]["status"] == "OK" and checks["threshold"]["source"] == "shipped"
    assert checks["threshold"]["n_nonmated"] * checks["threshold"]["target_fmr"] >= 3
    # the text: one line per check, the next command in the MISSING ones
    code, out, _ = _run(capsys, ["doctor", "--db", db])
    lines = out.splitlines()
    assert code == 1 and any(
        line.startswith("MISSING") and "`facebooth calibrate" in line for line in lines
    )
    # a gallery that does not exist is not created
    code, report, checks = _doctor(capsys, str(tmp_path / "none.sqlite"))
    assert code == 1 and checks["schema"]["status"] == "MISSING"
    assert "facebooth calibrate" in checks["schema"]["todo"]
    assert not (tmp_path / "none.sqlite").exists()


def test_doctor_on_a_calibrated_gallery(booth_root, tmp_path, capsys):
    only_calibrated = _copy(booth_root / "calibrated.sqlite", tmp_path / "calibrated.sqlite")
    code, _, checks = _doctor(capsys, only_calibrated)
    assert checks["calibration"]["status"] == "OK"
    assert len(checks["calibration"]["fit_residuals"]) == 4
    # a calibration is all a booth needs on its first day: the shipped model identifies
    assert code == 0 and checks["descriptor"]["status"] == "OK"
    db = _copy(booth_root / "gallery.sqlite", tmp_path / "gallery.sqlite")
    code, report, checks = _doctor(capsys, db, "--outbox", str(tmp_path / "outbox"))
    assert code == 0 and report["can_identify"]
    assert {c["status"] for c in report["checks"]} <= {"OK", "WARN"}
    assert checks["descriptor"]["descriptor"]["people"] > 0
    assert checks["subjects"]["subjects"] == 1 and checks["subjects"]["templates"] == 1
    assert checks["threshold"]["threshold"] is not None
    # the fixture's threshold carries no support: a warning, not a failure
    assert checks["threshold"]["status"] == "WARN" and checks["threshold"]["n_nonmated"] is None
    assert checks["outbox"]["kept"] == 0


def test_doctor_on_a_gallery_without_its_key(booth_root, tmp_path, monkeypatch, capsys):
    db = _copy(booth_root / "gallery.sqlite", tmp_path / "gallery.sqlite")
    monkeypatch.setenv("FACEBOOTH_KEY_DIR", str(tmp_path / "no-keys"))
    code, _, checks = _doctor(capsys, db)
    assert code == 1 and checks["key"]["status"] == "MISSING"
    assert "FACEBOOTH_MASTER_KEY" in checks["key"]["todo"]
    assert checks["calibration"]["status"] == "OK"  # the rest is still reported


# -- an older schema -------------------------------------------------------------------------
def _old_gallery(path) -> str:
    from gallery_db import make_engine, revision_history, upgrade

    previous = revision_history()[-2][0]
    engine = make_engine(str(path))
    try:
        upgrade(engine, previous)
    finally:
        engine.dispose()
    return previous


def test_an_older_gallery_is_upgraded_by_a_writing_command_only(tmp_path, capsys):
    from gallery_db import head_revision

    db = str(tmp_path / "old.sqlite")
    previous = _old_gallery(db)
    # reading commands refuse it in one line naming the command that upgrades it
    code, _, err = _run(capsys, ["gallery", "list", "--db", db])
    assert code == EXIT_FAILURE and err.count("\n") == 1
    assert f"run `facebooth db upgrade --db sqlite:///{db}`" in err
    code, _, checks = _doctor(capsys, db)
    assert code == 1 and checks["schema"]["revision"] == previous
    assert checks["schema"]["todo"] == f"facebooth db upgrade --db sqlite:///{db}"
    # a writing command upgrades it first, and says so in one line
    code, _, err = _run(capsys, ["outbox", "replay", "--outbox", str(tmp_path / "ob"), "--db", db])
    assert code == 0
    notices = [line for line in err.splitlines() if "schema upgraded" in line]
    assert len(notices) == 1 and f"from revision {previous} to {head_revision()}" in notices[0]
    code, out, _ = _run(capsys, ["db", "current", "--db", db, "--json"])
    assert json.loads(out)["up_to_date"]
