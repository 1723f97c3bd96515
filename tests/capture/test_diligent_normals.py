"""The DiLiGenT ground-truth normal maps: sign convention and integration accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from capture import diligent_normal_objects, load_diligent_normals
from reconstruct import integrate
from reconstruct._integrate import pixel_gradients
from tests.conftest import require_dataset


def made_mm(depth, truth):
    """Mean absolute depth error after median scaling (as BiNI evaluates it)."""
    ok = np.isfinite(depth) & np.isfinite(truth)
    scale = np.median(truth[ok] / depth[ok])
    return float(np.mean(np.abs(scale * depth[ok] - truth[ok])))


@pytest.fixture(scope="module")
def diligent(datasets):
    return require_dataset(datasets, "diligent_normals")


def test_objects_are_listed(diligent):
    names = diligent_normal_objects(diligent)
    assert {"bear", "cat", "cow", "pot1", "pot2"} <= set(names)


def test_normals_agree_with_the_depth_gradients(diligent):
    obj = load_diligent_normals(diligent / "bear")
    assert obj.normals.dtype == np.float32 and obj.normals.shape == obj.mask.shape + (3,)
    assert np.isnan(obj.normals[~obj.mask]).all()
    np.testing.assert_allclose(np.linalg.norm(obj.normals[obj.mask], axis=1), 1, atol=1e-5)
    gu, gv, ok = pixel_gradients(obj.normals, obj.mask, obj.intrinsics)
    log_depth = np.log(obj.depth_mm.astype(np.float64))
    d_row, d_col = np.gradient(log_depth)
    use = ok & np.isfinite(d_row) & np.isfinite(d_col)
    size = np.median(np.abs(d_col[use]))
    # our reading matches to a few per cent of the gradients' size; a flipped axis
    # would be off by about twice their size
    assert np.median(np.abs(gu[use] - d_col[use])) < 0.1 * size
    assert np.median(np.abs(gv[use] - d_row[use])) < 0.1 * size
    flipped_x = np.median(np.abs(-gu[use] - d_col[use]))
    assert flipped_x > 1.0 * size


@pytest.mark.parametrize(("name", "bound"), [("bear", 0.2), ("cat", 0.15)])
def test_adaptive_integration_reaches_bini_level(diligent, name, bound):
    # BiNI (Cao et al. 2022) reports 0.334 mm on bear and 0.074 mm on cat
    obj = load_diligent_normals(diligent / name)
    kw = dict(intrinsics=obj.intrinsics, tol=1e-4)
    adaptive = made_mm(
        integrate(obj.normals, obj.mask, discontinuities="adaptive", **kw), obj.depth_mm
    )
    plain = made_mm(integrate(obj.normals, obj.mask, **kw), obj.depth_mm)
    assert adaptive < bound
    assert adaptive < 0.5 * plain


def test_missing_files_are_reported(tmp_path):
    (tmp_path / "thing").mkdir()
    (tmp_path / "thing" / "mask.png").write_bytes(b"")
    with pytest.raises(OSError, match="missing normal_map.png, K.txt, depth_gt.npz"):
        load_diligent_normals(tmp_path / "thing")
    assert diligent_normal_objects(tmp_path) == []
