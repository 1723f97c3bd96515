"""Cone templates at enrolment and ``facebooth identify-image``: synthetic walkers
photographed under lamps the booth never used are recognised from one grey image."""

import json

import numpy as np
import pytest

from capture import SyntheticBooth, photo_crops
from capture._synth_photo import render_photo
from facebooth.booth._cones import (
    CONE_KIND,
    cone_template_data,
    cone_version,
    identify_image,
    unpack_template,
)
from facebooth.cli._main import main
from facebooth.outputs._images import write_png
from recognition import (
    align_face,
    initial_pose,
    photo_to_grid,
    prepare_photo,
    project_points,
    random_light_directions,
)

SEED = 7


def _aligned_truth(booth, subject, session):
    t = booth.render_truth(subject, session)
    return align_face(t.height_mm, t.normals, t.face_mask, t.mm_per_pixel, t.albedo), t


@pytest.fixture(scope="module")
def truth_template():
    booth = SyntheticBooth(seed=SEED)
    aligned, _ = _aligned_truth(booth, 0, 0)
    return booth, aligned, cone_template_data(aligned, n_rays=60)


def test_template_layout_and_round_trip(truth_template):
    _booth, aligned, data = truth_template
    G = aligned.mask.shape[0]
    assert data.kind == CONE_KIND and data.version == cone_version(G, n_rays=60)
    assert data.data.dtype == np.float32 and data.data.shape == (G * G, 4 + 60 + 1)
    cone = unpack_template(data.data, data.version, subject="a")
    np.testing.assert_array_equal(cone.cone.mask, aligned.mask)
    # canonical points: u, v of the grid and the aligned height
    u0, v0 = aligned.origin_mm
    i, j = np.nonzero(aligned.mask)
    np.testing.assert_allclose(cone.points_mm[:, 0], u0 + j * aligned.spacing_mm, atol=1e-3)
    np.testing.assert_allclose(cone.points_mm[:, 1], v0 - i * aligned.spacing_mm, atol=1e-3)
    np.testing.assert_allclose(cone.points_mm[:, 2], aligned.height[aligned.mask], atol=1e-3)
    # the last generator is the albedo image; rays are non-negative
    np.testing.assert_allclose(cone.cone.rays[-1], aligned.albedo[aligned.mask], rtol=1e-6)
    assert np.all(cone.cone.rays >= 0) and cone.cone.dims == 11
    with pytest.raises(ValueError, match="matrix must have shape"):
        unpack_template(data.data[:-1], data.version)
    with pytest.raises(ValueError, match="is not cone-v1"):
        unpack_template(data.data, "cone-v1.r60")


def test_pose_of_a_photo_is_recovered(truth_template):
    """The fitted pose puts the nose tip where the photo's ground truth has it."""
    booth, aligned, data = truth_template
    cone = unpack_template(data.data, data.version)
    light = np.array([0.45, 0.25, 0.86])
    image, truth = render_photo(booth, 0, 1, light, seed=3)
    photo_truth = align_face(
        truth.height_mm, truth.normals, truth.face_mask, truth.mm_per_pixel, truth.albedo
    )
    k = 1 / booth.rig.mm_per_pixel()
    photo = prepare_photo(image, aligned.spacing_mm, k)
    fits = [
        photo_to_grid(photo, cone.cone, cone.points_mm, initial_pose(c, px_per_mm=k))
        for c in photo_crops(image)
    ]
    fit = min(fits, key=lambda f: f.subspace_distance)
    col, row = fit.pose[0], fit.pose[1]
    true_row, true_col = photo_truth.nose_tip_px
    assert np.hypot(col - true_col, row - true_row) < 3.0
    assert abs(np.exp(fit.pose[2]) * truth.mm_per_pixel - 1) < 0.05  # scale within 5 %
    assert abs(np.rad2deg(fit.pose[5]) - photo_truth.roll) < 3.0
    assert fit.subspace_distance < 0.1
    # projection convention: the nose tip (0, 0, 0) lands on the pose's pixel
    c, r = project_points(np.zeros((1, 3)), fit.pose)
    assert c[0] == pytest.approx(col) and r[0] == pytest.approx(row)


@pytest.fixture(scope="module")
def enrolled(tmp_path_factory):
    root = tmp_path_factory.mktemp("cones")
    data = root / "data"
    args = ["synth", "--subjects", "4", "--sessions", "2", "--seed", str(SEED), "--out", str(data)]
    assert main(args) == 0
    db = str(root / "gallery.sqlite")
    sphere = str(data / "calibration" / "sphere")
    cal = ["calibrate", sphere, "--rig", "photoface-default", "--store", "--db", db]
    assert main([*cal, "--table-size", "4000"]) == 0
    for s in range(3):  # s0000..s0002 are enrolled (the shipped model); s0003 is not
        walker = data / "walkers" / f"s{s:04d}" / "session0"
        assert main(["enroll", "--subject", f"s{s:04d}", str(walker), "--db", db]) == 0
    return root, db


def _photo_png(path, booth, subject, session, light, seed):
    image, _ = render_photo(booth, subject, session, light, seed=seed)
    write_png(path, np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16))
    return image


def test_enrol_stores_cone_templates(enrolled):
    from gallery_db import Gallery

    _root, db = enrolled
    with Gallery(f"sqlite:///{db}") as g:
        kinds = {k: (shape, n) for k, _v, shape, n in g.template_kinds()}
    assert kinds["cone"][1] == 3  # one per enrolled capture, next to the normals template
    assert kinds["normals"][1] == 3
    assert kinds["cone"][0][1] == 4 + 80 + 1


def test_identify_image_ranks_the_photographed_person_first(enrolled, capsys):
    from gallery_db import Gallery

    root, db = enrolled
    booth = SyntheticBooth(seed=SEED)
    lights = random_light_directions(8, seed=3, max_angle=55)
    mated_best, correct, total = [], 0, 0
    for k, (subject, session) in enumerate([(s, q) for s in range(3) for q in (1, 2)]):
        png = root / f"photo_{subject}_{session}.png"
        _photo_png(png, booth, subject, session, lights[k], seed=k)
        capsys.readouterr()
        assert main(["identify-image", str(png), "--db", db, "--top", "3", "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        best = out["candidates"][0]
        assert out["template_kind"] == "cone" and len(out["candidates"]) == 3
        assert [c["distance"] for c in out["candidates"]] == sorted(
            c["distance"] for c in out["candidates"]
        )
        assert best["similarity"] == pytest.approx(1 - best["distance"])
        total += 1
        if best["subject"] == f"s{subject:04d}":
            correct += 1
            mated_best.append(best["distance"])
    assert correct / total >= 5 / 6
    # strangers: s0003 (in training, never enrolled) and s0009 (never seen)
    stranger_best = []
    with Gallery(f"sqlite:///{db}") as g:
        for k, subject in enumerate((3, 9)):
            image, _ = render_photo(booth, subject, 1, lights[6 + k], seed=20 + k)
            result = identify_image(g, image, top_k=3, px_per_mm=1 / booth.rig.mm_per_pixel())
            stranger_best.append(result.candidates[0].distance)
            event = g.event(result.event_id)
            assert event.kind == "identify" and event.template_kind == "cone"
    assert np.mean(stranger_best) > np.mean(mated_best)
    assert min(stranger_best) > np.median(mated_best)


def test_identify_image_errors(enrolled, tmp_path):
    from gallery_db import Gallery

    _root, db = enrolled
    png = tmp_path / "p.png"
    write_png(png, np.zeros((10, 10), np.uint16))
    with pytest.raises(SystemExit) as exc:
        main(["identify-image", str(png), "--db", db, "--top", "0"])
    assert exc.value.code == 2
    assert main(["identify-image", str(png), "--db", db]) == 1  # no face in a black image
    empty = tmp_path / "empty.sqlite"
    with Gallery(f"sqlite:///{empty}", create=True) as g:
        with pytest.raises(ValueError, match="no cone templates"):
            identify_image(g, np.zeros((48, 64)))
        with pytest.raises(ValueError, match="top_k must be at least 1"):
            identify_image(g, np.zeros((48, 64)), top_k=0)


def test_srgb_decoding():
    from facebooth.cli.identify_image import srgb_to_linear

    np.testing.assert_allclose(
        srgb_to_linear([0.0, 0.04045, 1.0]), [0, 0.04045 / 12.92, 1], rtol=1e-6
    )
    assert srgb_to_linear([0.5])[0] == pytest.approx(0.214, abs=1e-3)
