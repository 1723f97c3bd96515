"""The booth end to end through the command line: calibrate, train, enrol, identify,
verify, erase (watch: test_watch.py); refused captures; one transaction per enrolment."""

import csv
import json

import numpy as np
import pytest

from facebooth._errors import DECISION_EXIT_CODES
from facebooth.cli._main import main


@pytest.fixture(scope="module")
def booth_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("booth")
    assert (
        main(
            [
                "synth",
                "--subjects",
                "8",
                "--sessions",
                "2",
                "--seed",
                "7",
                "--out",
                str(root / "data"),
            ]
        )
        == 0
    )
    rows = list(csv.DictReader((root / "data" / "manifest.csv").open()))
    train = [r for r in rows if int(r["subject"][1:]) < 5]
    enrol = [r for r in rows if int(r["subject"][1:]) >= 5 and r["session"] == "0"]
    for name, subset in (("train.csv", train), ("enrol.csv", enrol)):
        with (root / "data" / name).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(subset)
    db = str(root / "gallery.sqlite")
    sphere = str(root / "data" / "calibration" / "sphere")
    assert (
        main(
            [
                "calibrate",
                sphere,
                "--rig",
                "photoface-default",
                "--store",
                "--db",
                db,
                "--table-size",
                "4000",
            ]
        )
        == 0
    )
    # No site training: a calibration is all a new booth needs; the shipped model identifies.
    # Training on these 5 people is refused before any reconstruction (too few people).
    train = ["train", "--manifest", str(root / "data" / "train.csv"), "--db", db]
    assert main([*train, "--holdout", "0.4"]) == 1
    assert main(["enroll", "--manifest", str(root / "data" / "enrol.csv"), "--db", db]) == 0
    return root, db


def _walker(root, subject, session):
    return str(root / "data" / "walkers" / f"s{subject:04d}" / f"session{session}")


def test_identify_and_verify_store_events(booth_data, capsys):
    root, db = booth_data
    capsys.readouterr()
    # The enrolled capture itself as the probe: its own subject must come first.
    code = main(["identify", _walker(root, 6, 0), "--db", db, "--top", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert out["decision"] in ("known", "unknown") and len(out["candidates"]) == 3
    assert code == DECISION_EXIT_CODES[out["decision"]]
    assert out["candidates"][0]["subject"] == "s0006"
    scores = [c["score"] for c in out["candidates"]]
    assert scores == sorted(scores, reverse=True)
    assert main(["verify", "--subject", "s0006", _walker(root, 6, 0), "--db", db, "--json"]) == 0
    ver = json.loads(capsys.readouterr().out)
    assert ver["subject"] == "s0006" and ver["score"] == pytest.approx(scores[0])
    assert ver["decision"] == "accept"
    assert main(["gallery", "show", "s0006", "--db", db, "--json"]) == 0
    shown = json.loads(capsys.readouterr().out)
    assert len(shown["events"]) >= 2  # the identify and the verify event name the subject


def test_bad_input_is_refused_clearly(booth_data, capsys, tmp_path):
    root, db = booth_data
    capsys.readouterr()
    assert main(["verify", "--subject", "nobody", _walker(root, 6, 1), "--db", db]) == 1
    assert "nobody" in capsys.readouterr().err
    # A duplicate enrolment id is refused and stores nothing new.
    assert main(["enroll", "--subject", "s0005", _walker(root, 5, 1), "--db", db]) == 1
    assert "already enrolled" in capsys.readouterr().err
    # A dark frame set (the lights did not fire) is refused; nothing is enrolled; an event says why.
    from capture import load_frameset, save_frameset

    fs = load_frameset(_walker(root, 7, 1))
    dark = fs.replace(
        frames=np.repeat(fs.dark[None] + 0.001, fs.n_lights, axis=0)
    )  # lights barely fired
    save_frameset(dark, tmp_path / "dark")
    assert (
        main(
            [
                "enroll",
                "--subject",
                "newcomer",
                _walker(root, 7, 1),
                str(tmp_path / "dark"),
                "--db",
                db,
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing stored" in err
    assert main(["gallery", "show", "newcomer", "--db", db]) == 1
    from gallery_db import Gallery

    with Gallery(db) as g:
        failed = g.events(kind="failed_capture", limit=5)
        assert failed and failed[0].source_path.endswith("dark")
    # Frames of another rig.
    other = fs.replace(rig="another-rig")
    save_frameset(other, tmp_path / "other")
    assert main(["identify", str(tmp_path / "other"), "--db", db]) == 1
    assert "rig" in capsys.readouterr().err


def test_erasure_removes_the_subject(booth_data, capsys):
    root, db = booth_data
    assert main(["gallery", "delete", "s0007", "--db", db, "--yes"]) == 0
    capsys.readouterr()
    code = main(["identify", _walker(root, 7, 0), "--db", db, "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == DECISION_EXIT_CODES[out["decision"]]  # a decision, not a failure
    assert out["candidates"] and all(c["subject"] != "s0007" for c in out["candidates"])
