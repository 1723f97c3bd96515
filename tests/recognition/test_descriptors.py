"""Normal-map descriptors: learned on a training population, discriminative on new people."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from recognition import (
    DESCRIPTOR_VERSION,
    CosineMatcher,
    NormalMapDescriptor,
    WithinScatterMatcher,
    cmc,
)

G = 24


@dataclass
class _Face:
    normals: np.ndarray
    albedo: np.ndarray
    mask: np.ndarray


def _faces(rng, n_people, n_sessions, *, bump_mm=2.0, hole=False):
    """Height fields = a shared dome + per-person bumps (a few mm) + per-session nuisance."""
    yy, xx = np.mgrid[0:G, 0:G] / (G - 1) * 2 - 1
    base = 30 * np.sqrt(np.clip(1.3 - xx**2 - yy**2, 0, None))
    basis = [
        np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 0.08)
        for cx, cy in rng.uniform(-0.7, 0.7, (12, 2))
    ]
    basis = np.stack(basis)
    mask = xx**2 + yy**2 < 0.95
    faces, labels = [], []
    for p in range(n_people):
        coef = rng.normal(size=12) * bump_mm
        alb = 0.5 + 0.1 * rng.normal(size=(G, G))
        for _ in range(n_sessions):
            h = base + np.tensordot(coef + 0.2 * rng.normal(size=12), basis, 1)
            h = h + 0.5 * rng.normal() * xx * 10  # a small tilt (expression/pose residue)
            gy, gx = np.gradient(h, 2.0 / (G - 1) * 80)  # grid spans 80 mm
            n = np.dstack([-gx, gy, np.ones_like(h)])  # y up = -row
            n /= np.linalg.norm(n, axis=2, keepdims=True)
            m = mask.copy()
            if hole:
                r, c = rng.integers(4, G - 8, 2)
                m[r : r + 4, c : c + 4] = False
            n[~m] = np.nan
            a = np.where(m, alb * rng.uniform(0.8, 1.2), np.nan)  # overall gain varies
            faces.append(_Face(n, a, m))
            labels.append(p)
    return faces, np.array(labels)


def test_descriptor_identifies_new_people():
    rng = np.random.default_rng(0)
    train, ytr = _faces(rng, 40, 3)
    test, yte = _faces(rng, 30, 2, hole=True)
    d = NormalMapDescriptor(n_components=40)
    Xtr = d.fit(train, ytr).transform(train)
    assert Xtr.dtype == np.float32
    assert Xtr.shape == (120, d.n_features_out_)
    assert set(d.feature_groups_) == {"normals", "albedo"}
    Xte = d.transform(test)
    for m in (
        CosineMatcher().fit(Xtr),
        WithinScatterMatcher(groups=d.feature_groups_).fit(Xtr, ytr),
    ):
        s = m.score(Xte[1::2], Xte[0::2])
        assert cmc(s, yte[1::2], yte[0::2], 1)[0] >= 0.9


def test_descriptor_albedo_gain_invariance_and_nan_handling():
    rng = np.random.default_rng(1)
    train, ytr = _faces(rng, 20, 3)
    d = NormalMapDescriptor(n_components=20).fit(train, ytr)
    f = train[0]
    brighter = _Face(f.normals, f.albedo * 3.0, f.mask)
    np.testing.assert_allclose(d.transform([brighter]), d.transform([f]), rtol=1e-4, atol=1e-4)
    empty = _Face(np.full_like(f.normals, np.nan), f.albedo, np.zeros_like(f.mask))
    with pytest.raises(
        ValueError, match=r"faces\[0\] has values on 0% of the descriptor's support"
    ):
        d.transform([empty])
    half = _Face(f.normals.copy(), f.albedo, f.mask.copy())
    half.mask[:, : half.mask.shape[1] // 2] = False
    half.normals[~half.mask] = np.nan
    cover = d.support_coverage([f, empty, half])
    assert cover[0] == 1.0 and cover[1] == 0.0 and 0.3 < cover[2] < 0.7
    with pytest.raises(ValueError, match=r"y must have shape \(60,\)"):
        NormalMapDescriptor().fit(train, ytr[:3])
    with pytest.raises(ValueError, match="n_components must be"):
        NormalMapDescriptor(n_components=0).fit(train, ytr)
    with pytest.raises(ValueError, match="normal_components must be one of"):
        NormalMapDescriptor(normal_components="z").fit(train, ytr)


def test_descriptor_state_round_trip_and_version():
    rng = np.random.default_rng(2)
    train, ytr = _faces(rng, 15, 3)
    for lda in (True, False):
        d = NormalMapDescriptor(n_components=10, lda=lda, use_albedo=not lda).fit(train, ytr)
        state = d.get_state()
        assert state["version"] == DESCRIPTOR_VERSION
        again = NormalMapDescriptor.from_state(state)
        np.testing.assert_array_equal(again.transform(train[:5]), d.transform(train[:5]))
        np.testing.assert_array_equal(again.feature_groups_, d.feature_groups_)
    state["version"] = "facebooth.normal-map-pca-lda/0"
    with pytest.raises(ValueError, match="descriptor state has version"):
        NormalMapDescriptor.from_state(state)


def test_derotate_removes_the_effect_of_a_tilted_frame():
    rng = np.random.default_rng(5)
    train, ytr = _faces(rng, 20, 3)
    a = np.deg2rad(3.0)
    rot = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    f = train[0]
    tilted = _Face(f.normals @ rot.T, f.albedo, f.mask)
    shift = {}
    for center in (False, True):
        d = NormalMapDescriptor(n_components=20, derotate=center, use_albedo=False)
        X = d.fit(train, ytr).transform(train)
        spread = np.median(np.linalg.norm(X[0::3] - X[1::3], axis=1))  # same person
        shift[center] = np.linalg.norm(d.transform([tilted])[0] - d.transform([f])[0]) / spread
    assert shift[True] < 0.1 * shift[False]
    # and the derotating descriptor survives a state round trip
    again = NormalMapDescriptor.from_state(d.get_state())
    np.testing.assert_array_equal(again.transform(train[:3]), d.transform(train[:3]))
