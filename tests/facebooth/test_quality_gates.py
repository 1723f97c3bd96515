"""Enrolment refuses a low-quality capture: each reason from a walker degraded on purpose,
a good walker passes, and the refusal stores nothing but its failed-capture event."""

import numpy as np
import pytest

from capture import SyntheticBooth, default_rig, save_frameset
from facebooth.booth import Booth, CaptureRejected
from facebooth.booth._calibrate import calibrate_rig
from facebooth.booth._services import align
from facebooth.booth._walker import reconstruct_walker, walker_quality

# Booth seed 31 is none of the seeds the limits were measured on (10-14).
SEED = 31


@pytest.fixture(scope="module")
def booth_data():
    booth = SyntheticBooth(seed=SEED, rig=default_rig())
    cal, _, _ = calibrate_rig(booth.render_sphere()[0], booth.rig, table_size=4000)
    walkers = {p: booth.render_walker(p, 0) for p in (0, 1)}
    return booth.rig, cal, walkers


def _occluded_cheek(fs, truth):
    """A hand over the face's right cheek (image right), from a quarter of the head's
    half-width off the midline: the flashes light nothing there."""
    cols = np.nonzero(truth.face_mask)[1]
    mid = int(np.median(cols))
    start = mid + int(0.25 * (np.percentile(cols, 99) - mid))
    frames = fs.frames.copy()
    frames[:, :, start:] = fs.dark[None, :, start:]
    return fs.replace(frames=frames)


def _weak_flash(fs, truth):
    """The third flash fired at 80 % of its power: no shading of the sphere explains it."""
    frames = fs.frames.astype(np.float64)
    frames[2] = fs.dark + 0.8 * (frames[2] - fs.dark)
    return fs.replace(frames=frames.astype(fs.frames.dtype))


def _mesh(fs, truth):
    """A coarse dark mesh over the face: 30 % of its 8 x 8-pixel blocks unlit."""
    h, w = fs.frames.shape[1:]
    blocks = np.random.default_rng(1).random(((h + 7) // 8, (w + 7) // 8)) < 0.3
    covered = np.kron(blocks, np.ones((8, 8), dtype=bool))[:h, :w] & truth.face_mask
    frames = fs.frames.copy()
    frames[:, covered] = fs.dark[covered]
    return fs.replace(frames=frames)


def _quality(rig, cal, fs):
    recon, _ = reconstruct_walker(fs, cal, rig)
    return walker_quality(recon, align(recon))


def test_a_good_walker_passes(booth_data):
    # person 1 is degraded three ways below: its good pass is their control
    rig, cal, walkers = booth_data
    q = _quality(rig, cal, walkers[1][0])
    assert q.passed and q.failed == () and 0 < q.score <= 1
    assert q.to_dict()["passed"] is True


@pytest.mark.parametrize(
    "degrade, person, reason",
    [
        (_occluded_cheek, 0, "coverage"),
        (_occluded_cheek, 1, "asymmetry"),
        (_weak_flash, 1, "photometric residual"),
        (_mesh, 1, "mask fraction"),
    ],
    ids=["cheek-coverage", "cheek-asymmetry", "weak-flash", "mesh"],
)
def test_a_degraded_walker_fails_for_its_reason(booth_data, degrade, person, reason):
    rig, cal, walkers = booth_data
    fs, truth = walkers[person]
    q = _quality(rig, cal, degrade(fs, truth))
    assert not q.passed and q.score == 0.0
    assert any(r.startswith(reason) for r in q.failed), q.failed


def test_enrolment_refuses_the_capture_and_stores_no_subject(booth_data, tmp_path):
    rig, cal, walkers = booth_data
    fs, truth = walkers[0]
    save_frameset(_occluded_cheek(fs, truth), tmp_path / "occluded")
    db = f"sqlite:///{tmp_path / 'g.sqlite'}"
    with Booth(db, rig=rig, need_models=False, create=True) as booth:
        booth.store_calibration(cal)
        with pytest.raises(CaptureRejected) as info:
            booth.enrol("s0000", [tmp_path / "occluded"])
        assert info.value.stage == "quality"
        assert str(info.value).startswith(
            "quality: capture quality too low for enrolment: coverage "
        )
        assert str(info.value).endswith("; pass again")
        assert not booth.gallery.has_subject("s0000")
        failed = booth.gallery.events(kind="failed_capture", limit=1)[0]
        assert failed.source_path == str(tmp_path / "occluded")
