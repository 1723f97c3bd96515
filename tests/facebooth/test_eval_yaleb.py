"""``facebooth eval yaleb`` on three subjects at a reduced resolution."""

import json

import numpy as np
import pytest

from capture import PcaFaceModel, load_yaleb
from facebooth.cli._main import main
from facebooth.evaluate._yaleb import (
    _lit_frames,
    build_cones,
    shape_priors,
    subject_surface,
    yaleb_model_basis,
)
from recognition import cone_template, fit_albedo, height_normals, scale_tilt
from tests.conftest import require_dataset

METHODS = {
    "correlation",
    "eigenfaces",
    "eigenfaces_wo3",
    "linear_subspace",
    "cones_attached",
    "cones_cast",
    "cones_cast_subspace",
}


def test_eval_yaleb_quick_run(datasets, tmp_path, capsys):
    root = require_dataset(datasets, "yaleb_cropped")
    require_dataset(datasets, "sfm_face_model")  # the default shape prior's face model
    out = tmp_path / "yaleb"
    code = main(
        ["eval", "yaleb", "--data", str(root), "--subjects", "1", "2", "3", "--size", "24", "21",
         "--rays", "40", "--dims", "9", "--json", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["subjects"] == 3 and result["train_subset"] == 1
    assert set(result["error_rate"]) == METHODS | {"cones_attached_l2", "cones_cast_l2"}
    for rates in result["error_rate"].values():
        assert set(rates) == {"2", "3", "4", "5"}
        assert all(0.0 <= r <= 1.0 for r in rates.values())
    assert result["counts"]["images_per_subset"] == {"1": 21, "2": 36, "3": 36, "4": 42, "5": 57}
    assert result["time_s"]["build_per_subject"] > 0 and result["time_s"]["classify_per_probe"] > 0
    assert result["environment"]["blas_threads"] == 1
    er = result["error_rate"]
    # the cones recognise near-frontal lights and beat correlation where the light is extreme
    assert er["cones_cast"]["2"] == 0.0 and er["cones_cast"]["3"] == 0.0
    assert er["cones_cast"]["5"] < er["correlation"]["5"]
    n_wrong = round(er["cones_cast"]["5"] * 57) + round(er["cones_cast"]["4"] * 42)
    assert len(result["failures"]["cones_cast"]) == n_wrong
    src = result["error_sources"]
    assert (
        src["errors"] == n_wrong == sum(src["by_subject"].values()) == sum(src["by_light"].values())
    )
    assert "Huber NNLS" in result["config"]["cone_distance"]
    assert "shot-noise weights 1 / (5 + (x + fit) / 2)" in result["config"]["cone_distance"]
    assert "pixels >= 240 left out" in result["config"]["cone_distance"]
    assert result["config"]["shape_prior_weight"] == 0.5
    assert result["config"]["model_prior_weight"] == 0.5 and result["config"]["model_reg"] == 30
    assert "Surrey Face Model (ridge 30, plane left out)" in result["config"]["surface"]
    assert result["config"]["column_tilt"] == 0.0
    assert "left-right plane slope times 0" in result["config"]["surface"]
    assert result["config"]["unlit_training_frames_dropped"] == 0  # B01-B03 have none
    assert result["config"]["probe_alignment"].startswith("translations by 2 pixels")
    report = (out / "report.md").read_text()
    assert "Where the cones_cast errors come from" in report
    assert "Probe alignment: translations by 2 pixels" in report
    assert (out / "report.md").exists() and (out / "results.json").exists()
    if n_wrong:
        assert (out / "worst_cones_cast.png").exists()


def test_eval_yaleb_usage_errors(tmp_path, capsys):
    assert main(["eval", "yaleb", "--data", str(tmp_path), "--rays", "2"]) == 2
    assert "--rays must be at least 4" in capsys.readouterr().err
    assert main(["eval", "yaleb", "--data", str(tmp_path / "none")]) == 1
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize(
    "bad",
    [
        ["--dims", "0"],
        ["--height-scale", "0"],
        ["--huber-threshold", "0"],
        ["--shortlist", "0"],
        ["--shape-prior", "1"],
        ["--shape-prior", "-0.1"],
        ["--model-prior", "1.5"],
        ["--model-reg", "-1"],
        ["--column-tilt", "-0.5"],
        ["--column-tilt", "2"],
        ["--noise-floor", "-1"],
        ["--saturation", "-1"],
        ["--shift-search", "-1"],
        ["--shift-shortlist", "0"],
    ],
)
def test_eval_yaleb_rejects_bad_options(tmp_path, capsys, bad):
    assert main(["eval", "yaleb", "--data", str(tmp_path), *bad]) == 2


def test_eval_yaleb_least_squares_variant(datasets, capsys):
    root = require_dataset(datasets, "yaleb_cropped")
    code = main(
        ["eval", "yaleb", "--data", str(root), "--subjects", "1", "2", "--size", "16", "14",
         "--rays", "20", "--dims", "5", "--loss", "l2", "--normals", "ps", "--json"]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["error_rate"]) == METHODS  # no robust variant keys without --loss huber
    assert result["config"]["cone_distance"] == "least-squares NNLS"
    assert result["config"]["surface"].endswith("cone normals from photometric stereo")


def test_black_training_frames_are_left_out():
    rng = np.random.default_rng(0)
    frames = rng.uniform(40, 200, size=(7, 6, 5))
    frames[4] = rng.uniform(0, 3, size=(6, 5))  # the strobe did not fire
    assert list(_lit_frames(frames)) == [True] * 4 + [False] + [True] * 2
    assert _lit_frames(frames[[0, 1, 2]]).all()


def test_shape_prior_blends_the_height(datasets):
    root = require_dataset(datasets, "yaleb_cropped")
    data = load_yaleb(root, subjects=[1, 2], size=(24, 21))
    train = data.select(data.subset == 1)
    surf = subject_surface(train, 0)
    assert surf["images"].shape == (7, 24, 21) and abs(np.median(surf["height"])) < 1e-9
    kw = dict(rays=12, dims=None, height_scale=0.6, extra="none", shadows="attached")
    own = build_cones(surf, **kw)
    prior = np.zeros_like(surf["height"])  # a flat prior halves the relief
    half = build_cones(surf, prior_height=prior, prior_weight=0.5, **kw)
    flat = cone_template(*_flattened(surf, 0.5), n_rays=12, dims=None, shadows="attached")
    np.testing.assert_allclose(half.rays, flat.rays, rtol=1e-5, atol=1e-5)
    assert not np.allclose(own.rays, half.rays, atol=1e-3)
    level = build_cones(surf, prior_height=prior, prior_weight=0.5, column_tilt=0.0, **kw)
    flat_level = cone_template(
        *_flattened(surf, 0.5, column_tilt=0.0), n_rays=12, dims=None, shadows="attached"
    )
    np.testing.assert_allclose(level.rays, flat_level.rays, rtol=1e-5, atol=1e-5)


def _flattened(surf, factor, column_tilt=1.0):
    h = scale_tilt(factor * surf["height"], column=column_tilt)
    n = height_normals(h)
    a = fit_albedo(surf["images"], surf["lights"], n)
    return np.where(np.isfinite(a), a, 0.0), n, h


def test_missing_face_model_is_a_usage_error(datasets, tmp_path, capsys):
    root = require_dataset(datasets, "yaleb_cropped")
    args = ["eval", "yaleb", "--data", str(root), "--subjects", "1", "2", "--size", "16", "14"]
    assert main([*args, "--face-model", str(tmp_path / "none")]) == 2
    assert "--model-prior 0" in capsys.readouterr().err


def test_shape_priors_blend_the_median_with_each_model_fit():
    rng = np.random.default_rng(3)
    rows, cols = np.mgrid[:10, :9]
    mean_height = -0.1 * ((rows - 5) ** 2 + (cols - 4) ** 2)
    basis_height = rng.normal(size=(10, 9, 3))
    coefs = rng.normal(size=(4, 3))
    surfaces = [{"height": mean_height + basis_height @ c} for c in coefs]
    median = np.median([sf["height"] for sf in surfaces], axis=0)
    alone = shape_priors(surfaces)
    assert len(alone) == 4 and all(np.array_equal(p, median) for p in alone)
    mixed = shape_priors(
        surfaces, model_basis=(mean_height, basis_height), model_weight=0.5, reg=0.0
    )
    for sf, p in zip(surfaces, mixed, strict=True):  # an exact fit gives the height itself
        np.testing.assert_allclose(p, 0.5 * median + 0.5 * sf["height"], atol=1e-9)


def test_face_model_on_the_yaleb_grid(datasets):
    model = PcaFaceModel(require_dataset(datasets, "sfm_face_model"))
    mean_height, basis_height = yaleb_model_basis(model, (48, 42))
    assert basis_height.shape == (48, 42, 63)
    assert np.isfinite(mean_height).mean() > 0.95  # the crops show the face, the model covers it
    row, col = np.unravel_index(np.nanargmax(mean_height), mean_height.shape)
    assert 21 <= row <= 27 and 19 <= col <= 22  # the nose tip, between the eyes and the mouth
    half, _ = yaleb_model_basis(model, (24, 21))  # heights in pixels of the coarser grid

    def relief(h):
        return np.nanmax(h) - np.nanmedian(h)

    assert relief(half) == pytest.approx(relief(mean_height) / 2, rel=0.1)
