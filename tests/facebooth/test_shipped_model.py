"""The shipped model: its file, loading it by default, training that refuses what the data
cannot support, and decisions at a threshold for a false-match rate."""

import hashlib
import json

import numpy as np
import pytest

from facebooth.booth import _services
from facebooth.booth._shipped import (
    load_shipped_models,
    read_model_file,
    shipped_model_header,
    shipped_model_path,
    write_model_file,
)
from recognition import AlignedFace

G = 64


def _face(height, albedo):
    gy, gx = np.gradient(height)
    n = np.stack([-gx, gy, np.ones_like(height)], axis=-1)  # rows go down: y = -row
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return AlignedFace(
        normals=n.astype(np.float32),
        albedo=albedo.astype(np.float32),
        height=height.astype(np.float32),
        mask=np.ones((G, G), bool),
        spacing_mm=2.5,
        origin_mm=(-80.0, 80.0),
        rotation=np.eye(3),
        yaw=0.0,
        pitch=0.0,
        roll=0.0,
        nose_tip_px=(0.0, 0.0),
        nose_tip_mm=np.zeros(3),
        asymmetry_mm=0.0,
        asymmetry_deg=0.0,
    )


def population(people, sessions, seed=0, noise=0.15):
    """Faces whose identity is a smooth random field: people differ, sessions add noise."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[-1 : 1 : G * 1j, -1 : 1 : G * 1j]
    base = 30 * np.sqrt(np.clip(1.2 - x**2 - y**2, 0, None))
    modes = np.stack([np.cos(a * x + b * y + c) for a, b, c in rng.uniform(0, 4, (24, 3))])
    faces, labels = [], []
    for p in range(people):
        identity = np.tensordot(rng.normal(size=24), modes, axes=1)
        for _ in range(sessions):
            h = base + identity + np.tensordot(rng.normal(0, noise, 24), modes, axes=1)
            h = h + rng.normal(0, 0.05, (G, G))  # sensor noise: no face is exactly low-rank
            albedo = 0.5 + 0.02 * identity + rng.normal(0, 0.01, (G, G))
            faces.append(_face(h, albedo))
            labels.append(f"p{p:03d}")
    return faces, labels


@pytest.fixture(scope="module")
def trained():
    faces, labels = population(40, 3)
    return _services.train_models(faces, labels, target_fmr=0.01, holdout=0.5, n_boot=20)


def test_the_threshold_rests_on_the_held_out_comparisons(trained):
    s = trained.support
    # 20 held-out people x 3 captures: C(60, 2) pairs, 20 x 3 of them mated
    assert (s.n_people, s.n_mated, s.n_nonmated) == (20, 60, 60 * 59 // 2 - 60)
    assert s.smallest_supported_fmr == pytest.approx(3 / s.n_nonmated)
    assert s.interval.low <= trained.threshold <= s.interval.high
    # the estimated FMR at the threshold is the target, and grows below it
    assert trained.estimated_fmr(trained.threshold) == pytest.approx(0.01, rel=0.05)
    assert trained.estimated_fmr(trained.threshold - 0.2) > 0.01
    # far above the threshold the tail model would extrapolate: the estimate stops at 3/n
    far = trained.threshold + 10.0
    assert trained.support.calibration.fmr(far) < s.smallest_supported_fmr
    assert trained.estimated_fmr(far) == s.smallest_supported_fmr


def test_decisions_at_a_rate_or_an_explicit_threshold(trained):
    looser = trained.at_fmr(0.05)
    assert looser.threshold < trained.threshold and looser.target_fmr == 0.05
    with pytest.raises(ValueError, match=r"below what 1710 non-mated comparisons support"):
        trained.at_fmr(1e-4)
    fixed = trained.with_threshold(0.9)
    assert fixed.threshold == 0.9 and fixed.target_fmr == pytest.approx(trained.estimated_fmr(0.9))


def test_training_plans_are_checked_before_any_work():
    labels = [f"p{p}" for p in range(4) for _ in range(2)]
    with pytest.raises(ValueError, match="at least 10 people .* got 4 people"):
        _services.check_training_plan(labels, holdout=0.3, target_fmr=1e-3)
    labels = [f"p{p}" for p in range(12) for _ in range(2)]
    with pytest.raises(ValueError, match=r"needs at least 3000 non-mated .* 4 held-out people"):
        _services.check_training_plan(labels, holdout=0.3, target_fmr=1e-3)
    # 4 held-out people with 2 captures each: C(8, 2) - 4 = 24 comparisons
    assert _services.check_training_plan(labels, holdout=0.3, target_fmr=0.2) == 24


def test_research_training_without_support_says_so():
    faces, labels = population(12, 2, seed=1)
    with pytest.raises(ValueError, match="needs at least 3000 non-mated comparisons"):
        _services.train_models(faces, labels, target_fmr=1e-3, n_boot=5)
    models = _services.train_models(faces, labels, target_fmr=1e-3, require_support=False)
    assert models.support is None and models.estimated_fmr(0.5) is None
    with pytest.raises(ValueError, match="no score calibration"):
        models.at_fmr(0.01)


def test_model_file_round_trip_is_byte_for_byte_repeatable(trained, tmp_path):
    provenance = {"name": "test-model", "command": "test"}
    a = write_model_file(tmp_path / "a.npz", trained, provenance)
    b = write_model_file(tmp_path / "b.npz", trained, provenance)
    assert a == b == hashlib.sha256((tmp_path / "a.npz").read_bytes()).hexdigest()
    models, header = read_model_file(tmp_path / "a.npz")
    assert header["provenance"] == provenance and models.source == "shipped"
    assert models.template_version.endswith("+test-model")
    faces, _ = population(2, 1, seed=9)
    np.testing.assert_allclose(
        models.descriptor.transform(faces), trained.descriptor.transform(faces), atol=1e-4
    )
    assert models.support.calibration.threshold_at(0.01) == pytest.approx(trained.threshold)
    assert not list(tmp_path.glob("*.partial"))


def test_a_damaged_or_foreign_model_file_is_refused(trained, tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz cannot be read"):
        read_model_file(tmp_path / "junk.npz")
    import zipfile

    path = tmp_path / "m.npz"
    write_model_file(path, trained, {"name": "m"})
    with zipfile.ZipFile(path) as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    header = json.loads(entries["model.json"])
    header["format"] = 99
    entries["model.json"] = json.dumps(header).encode()
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in entries.items():
            zf.writestr(n, data)
    with pytest.raises(ValueError, match="has format 99"):
        read_model_file(path)


def test_the_shipped_model_is_packaged_with_its_support():
    assert shipped_model_path().is_file(), "the shipped model file is missing from the package"
    models = load_shipped_models()
    header = shipped_model_header()
    support = header["support"]
    assert models.source == "shipped" and models.target_fmr == 1e-3
    # the threshold rests on enough comparisons for its FMR, and lies in its interval
    assert support["n_nonmated"] * models.target_fmr >= 3
    assert support["interval"][0] <= models.threshold <= support["interval"][1]
    assert header["provenance"]["command"].startswith("facebooth model build")
    assert header["provenance"]["synthetic_booth"]["faces"] == "procedural"


def test_a_gallery_without_models_identifies_with_the_shipped_one(tmp_path):
    from gallery_db import Gallery, NotFoundError

    with Gallery(f"sqlite:///{tmp_path / 'g.sqlite'}", create=True) as gallery:
        models = _services.load_models(gallery)
        assert models.source == "shipped"
        with pytest.raises(NotFoundError):
            _services.load_models(gallery, shipped=False)
        with pytest.raises(ValueError, match="only site-trained models"):
            _services.store_models(gallery, models)
