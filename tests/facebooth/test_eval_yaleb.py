"""``facebooth eval yaleb`` on three subjects at a reduced resolution."""

import json
from dataclasses import replace

import numpy as np
import pytest

from capture import PcaFaceModel
from facebooth.cli._main import main
from facebooth.evaluate._yaleb_protocol import YaleBProtocol, evaluate
from recognition import (
    height_normals,
    lit_frames,
    shape_priors,
    yaleb_model_basis,
)
from tests.conftest import require_dataset
from tests.facebooth._usage import usage_error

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
    assert result["config"]["unlit_training_frames_dropped"] == 0  # B01-B03 have none
    assert json.loads((out / "results.json").read_text())["error_rate"] == er
    report = (out / "report.md").read_text()
    assert report.count("| cones_cast |") == 1  # the table has one row per method
    assert (out / "worst_cones_cast.png").exists() == bool(n_wrong)


def test_eval_yaleb_usage_errors(tmp_path, capsys):
    assert "--rays" in usage_error(
        capsys, ["eval", "yaleb", "--data", str(tmp_path), "--rays", "2"]
    )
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
        ["--size", "7", "42"],
    ],
)
def test_eval_yaleb_rejects_bad_options(tmp_path, capsys, bad):
    err = usage_error(capsys, ["eval", "yaleb", "--data", str(tmp_path), *bad])
    assert bad[0] in err


def test_eval_yaleb_least_squares_variant(datasets, capsys):
    root = require_dataset(datasets, "yaleb_cropped")
    code = main(
        ["eval", "yaleb", "--data", str(root), "--subjects", "1", "2", "--size", "16", "14",
         "--rays", "20", "--dims", "5", "--loss", "l2", "--normals", "ps", "--json"]
    )  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result["error_rate"]) == METHODS  # no robust variant keys without --loss huber
    assert result["config"]["shape_prior_weight"] == 0.0  # no prior on photometric-stereo normals


# A tiny Yale B of known answer: Lambertian faces of distinct shape and albedo rendered under
# the protocol's lights (subset 1 near the axis, subsets 2-5 further out), no noise.
_LIGHTS = [(0, 0), (10, 0), (-10, 0), (0, 10), (0, -10), (5, 5), (-5, -5)]  # subset 1
_LIGHTS += [(20, 10), (-20, -10), (25, 0)]  # subset 2
_LIGHTS += [(35, 15), (-40, 10), (0, 45)]  # subset 3
_LIGHTS += [(60, 10), (-55, -20)]  # subset 4
_LIGHTS += [(85, 10), (-80, 0)]  # subset 5


def _lambertian_yaleb(n_subjects=3, shape=(20, 18)):
    from capture import YaleBSet, yaleb_light_direction, yaleb_subset

    rng = np.random.default_rng(7)
    rows, cols = np.mgrid[: shape[0], : shape[1]].astype(float)
    az, el = np.array(_LIGHTS, dtype=float).T
    lights = yaleb_light_direction(az, el)
    images, labels, names = [], [], []
    for k in range(n_subjects):
        r0, c0 = shape[0] / 2 + rng.uniform(-2, 2), shape[1] / 2 + rng.uniform(-2, 2)
        height = 6.0 * np.exp(-((rows - r0) ** 2 + (cols - c0) ** 2) / (2 * rng.uniform(12, 30)))
        albedo = 0.5 + 0.4 * rng.uniform(size=shape)
        shading = np.clip(height_normals(height) @ lights.T, 0.0, None)  # (H, W, n_lights)
        images += list(np.moveaxis(200.0 * albedo[..., None] * shading, -1, 0))
        labels += [k] * len(lights)
        names += [f"yaleB{k + 1:02d}_P00A{a:+04.0f}E{e:+03.0f}.pgm" for a, e in _LIGHTS]
    return YaleBSet(
        images=np.asarray(images, dtype=np.float32),
        subjects=tuple(f"yaleB{k + 1:02d}" for k in range(n_subjects)),
        labels=np.asarray(labels),
        azimuth=np.tile(az, n_subjects),
        elevation=np.tile(el, n_subjects),
        light_directions=np.tile(lights, (n_subjects, 1)),
        subset=np.tile(yaleb_subset(az, el), n_subjects),
        bad=np.zeros(len(labels), dtype=bool),
        names=tuple(names),
    )


def test_protocol_recognises_every_probe_of_lambertian_subjects():
    data = _lambertian_yaleb()
    assert set(data.subset) == {1, 2, 3, 4, 5}
    protocol = YaleBProtocol(rays=24, dims=6, model_prior=0.0, shift_search=0)
    result, _ = evaluate(data, protocol)
    for name in ("cones_attached", "cones_cast", "cones_cast_subspace"):
        assert result["error_rate"][name] == {"2": 0.0, "3": 0.0, "4": 0.0, "5": 0.0}, name
        assert result["failures"][name] == []
    assert result["counts"]["images_per_subset"] == {"1": 21, "2": 9, "3": 9, "4": 6, "5": 6}


def test_protocol_names_the_subject_without_enough_lit_frames():
    data = _lambertian_yaleb()
    first = np.flatnonzero((data.labels == 1) & (data.subset == 1))
    images = data.images.copy()
    images[first[:5]] = 0.0  # the strobe failed five times for the second subject
    data = replace(data, images=images)
    with pytest.raises(ValueError, match="yaleB02 has fewer than 3 lit"):
        evaluate(data, YaleBProtocol(rays=24, dims=6, model_prior=0.0, shift_search=0))


def test_black_training_frames_are_left_out():
    rng = np.random.default_rng(0)
    frames = rng.uniform(40, 200, size=(7, 6, 5))
    frames[4] = rng.uniform(0, 3, size=(6, 5))  # the strobe did not fire
    assert list(lit_frames(frames)) == [True] * 4 + [False] + [True] * 2
    assert lit_frames(frames[[0, 1, 2]]).all()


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
