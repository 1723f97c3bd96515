"""The booth through its Python API, without argparse: calibrate, train, enrol, identify,
verify; refused captures stored as events; the typed results."""

import numpy as np
import pytest

from capture import load_frameset, load_rig, read_manifest
from facebooth.booth import Booth, CaptureRejected, Enrolment, WalkerIdentification
from facebooth.booth._calibrate import calibrate_rig
from facebooth.booth._synthesis import write_synthetic_booth


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A gallery with the rig's calibration only: the shipped model identifies."""
    root = tmp_path_factory.mktemp("api")
    data = write_synthetic_booth(root / "data", subjects=7, sessions=2, seed=7)
    entries = read_manifest(data["manifest"])
    db = f"sqlite:///{root / 'gallery.sqlite'}"
    rig = load_rig("photoface-default")
    calibration, _, _ = calibrate_rig(load_frameset(data["calibration"]), rig, table_size=4000)
    with Booth(db, rig=rig, need_models=False, create=True) as booth:
        booth.store_calibration(calibration)
    walkers = {(e.subject, e.session): e.path for e in entries}
    return db, walkers


def test_enrol_then_identify_and_verify(trained):
    db, walkers = trained
    with Booth(db, booth_id="api-booth") as booth:
        enrolment = booth.enrol("s0005", [walkers["s0005", "0"]], name="Five")
        assert isinstance(enrolment, Enrolment) and len(enrolment.capture_ids) == 1
        assert enrolment.n_templates == 2  # the descriptor's and the cone template
        assert enrolment.to_dict() == {
            "subject": "s0005",
            "captures": list(enrolment.capture_ids),
            "templates": 2,
        }
        booth.enrol("s0006", [walkers["s0006", "0"]])
        with pytest.raises(ValueError, match="already enrolled"):
            booth.enrol("s0005", [walkers["s0005", "1"]])

        found = booth.identify(walkers["s0005", "1"], top_k=2)
        assert isinstance(found, WalkerIdentification)
        # a good walker's quality is reported with the decision
        assert found.to_dict()["quality"] == found.quality.to_dict()
        assert found.quality.passed and 0 < found.quality.score <= 1
        best = found.search.candidates[0]
        assert (best.subject, best.rank) == ("s0005", 1)
        assert found.search.decision == (
            "known" if best.score >= found.search.threshold else "unknown"
        )
        assert [c.rank for c in found.search.candidates] == [1, 2]
        event = booth.gallery.events(kind="identify", limit=1)[0]
        assert event.id == found.search.event_id and event.booth_id == "api-booth"
        assert [c.subject for c in event.candidates] == ["s0005", "s0006"]
        payload = found.to_dict()
        assert payload["candidates"][0]["subject"] == "s0005"
        assert payload["candidates"][0]["score"] == best.score
        # the estimated false-match rate of a threshold at the score, from the calibration
        fmr = payload["candidates"][0]["estimated_fmr"]
        assert fmr == pytest.approx(booth.models.estimated_fmr(best.score))
        assert payload["model"]["source"] == "shipped"
        assert payload["margin"] == pytest.approx(best.score - found.search.threshold)
        assert payload["crop_method"] in ("haar", "bright")

        claim = booth.verify("s0006", walkers["s0006", "0"])  # the enrolled capture itself
        other = booth.verify("s0006", walkers["s0005", "1"])
    assert claim["score"] > other["score"]
    assert claim["decision"] == ("accept" if claim["score"] >= claim["threshold"] else "reject")


def test_training_too_few_people_is_refused_before_reconstruction(trained, monkeypatch):
    db, walkers = trained
    from capture import ManifestEntry

    entries = [
        ManifestEntry(f"s{p:04d}", str(k), walkers[f"s{p:04d}", str(k)])
        for p in range(5)
        for k in "01"
    ]

    def no_reconstruction(*args, **kwargs):
        raise AssertionError("a frame set was reconstructed")

    monkeypatch.setattr(Booth, "reconstruct", no_reconstruction)
    with Booth(db, need_models=False) as booth:
        with pytest.raises(ValueError, match="at least 10 people .* got 5 people"):
            booth.train(entries)


def test_decisions_at_a_chosen_false_match_rate(trained):
    db, walkers = trained
    with Booth(db) as stored, Booth(db, threshold_fmr=1e-2) as looser:
        assert looser.models.threshold < stored.models.threshold
        assert looser.models.target_fmr == 1e-2
    with pytest.raises(ValueError, match="non-mated comparisons support"):
        Booth(db, threshold_fmr=1e-9)
    with pytest.raises(ValueError, match="threshold or threshold_fmr, not both"):
        Booth(db, threshold=0.5, threshold_fmr=1e-3)


def test_a_frame_set_of_another_rig_is_refused_and_recorded(trained, tmp_path):
    db, walkers = trained
    fs = load_frameset(walkers["s0001", "1"])
    from capture import save_frameset

    other = tmp_path / "other"
    save_frameset(fs.replace(rig="other-rig"), other)
    with Booth(db) as booth:
        with pytest.raises(CaptureRejected, match="this booth's rig is 'photoface-default'"):
            booth.reconstruct(other)
        failed = booth.gallery.events(kind="failed_capture", limit=1)[0]
    assert failed.source_path == str(other)


def test_reconstruct_returns_the_typed_capture(trained):
    db, walkers = trained
    with Booth(db) as booth:
        capture = booth.reconstruct(walkers["s0002", "0"], align=True)
    details = capture.details
    assert details.to_dict()["crop"]["box"] == list(details.crop.box)
    assert details.frames.shape[1:] == capture.reconstruction.shape
    assert capture.vector.dtype == np.float32 and capture.aligned is not None
    assert list(capture.reconstruction.timings) == [
        "register", "ambient", "crop", "normals", "mask", "integrate", "total",
    ]  # fmt: skip


def test_a_booth_without_models_of_its_own_uses_the_shipped_ones(tmp_path, monkeypatch):
    with Booth(f"sqlite:///{tmp_path / 'empty.sqlite'}", create=True) as booth:
        assert booth.models.source == "shipped"
    # without the shipped file either, a booth cannot decide: one line saying so
    from facebooth.booth import _shipped

    monkeypatch.setattr(_shipped, "shipped_model_path", lambda: tmp_path / "absent.npz")
    with pytest.raises(ValueError, match="shipped model .*absent.npz is missing"):
        Booth(f"sqlite:///{tmp_path / 'empty.sqlite'}")
