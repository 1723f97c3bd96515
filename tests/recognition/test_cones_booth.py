"""Cone templates from synthetic booth reconstructions recognise photos under unseen lamps."""

import numpy as np

from recognition import ConeMatcher, cone_template, render_lamp_photos


def _downsample(a, f):
    h, w = (a.shape[0] // f) * f, (a.shape[1] // f) * f
    a = a[:h, :w]
    return a.reshape(h // f, f, w // f, f, *a.shape[2:]).mean(axis=(1, 3))


def _walkers(n_subjects):
    from capture import SyntheticBooth

    booth = SyntheticBooth(seed=0)
    truths = [booth.render_walker(subject=k, session=0, motion=False)[1] for k in range(n_subjects)]
    # one grid for all: the union of the face masks, at 1/8 of the resolution
    union = np.any([t.face_mask for t in truths], axis=0)
    r, c = np.nonzero(union)
    sl = np.s_[r.min() : r.max() + 1, c.min() : c.max() + 1]
    f = 8
    out = []
    for t in truths:
        m = t.face_mask[sl]
        small_m = _downsample(m.astype(float), f) == 1.0  # pixels fully on the skin
        n = _downsample(np.where(m[..., None], t.normals[sl], 0.0), f)
        n /= np.linalg.norm(n, axis=-1, keepdims=True) + 1e-12
        alb = _downsample(np.where(m, t.albedo[sl], 0.0), f)
        h = _downsample(np.where(m, t.height_mm[sl], 0.0), f) / (t.mm_per_pixel * f)
        n[~small_m] = np.nan
        h[~small_m] = np.nan
        out.append((alb, n, h, small_m))
    return out


def test_booth_templates_identify_photos_under_random_lamps():
    walkers = _walkers(3)
    grid = np.all([w[3] for w in walkers], axis=0)  # pixels every template covers
    templates = [
        cone_template(a, n, h, grid, n_rays=60, dims=11, height_scale=0.7) for a, n, h, _ in walkers
    ]
    matcher = ConeMatcher("subspace").fit(templates, ["s0", "s1", "s2"])
    exact = ConeMatcher("cone").fit(templates, ["s0", "s1", "s2"])
    correct = total = 0
    for k, (a, n, h, m) in enumerate(walkers):
        photos, lights = render_lamp_photos(a, n, h, m, n=8, seed=10 + k, max_angle=70)
        assert photos.shape == (8,) + m.shape and np.all((photos >= 0) & (photos <= 1))
        assert np.all(np.arccos(lights[:, 2]) <= np.deg2rad(70) + 1e-9)
        pred = matcher.predict(photos)
        correct += int(np.sum(pred == f"s{k}"))
        total += len(pred)
        assert np.all(exact.predict(photos) == f"s{k}")
    assert correct / total >= 0.9
