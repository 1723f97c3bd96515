"""The rig model and the built-in PHOTOFACE-like rig."""

import json

import numpy as np
import pytest

from capture import default_rig, load_rig, save_rig


def test_default_rig_is_photoface_like():
    rig = default_rig()
    assert rig.n_lights == 4 and rig.image_size == (640, 480)
    assert rig.subject_distance_m == pytest.approx(2.0)
    pos = rig.light_positions
    # One light in each quadrant around the camera: the corners of a rectangle ...
    assert sorted(zip(np.sign(pos[:, 0]), np.sign(pos[:, 1]), strict=True)) == [
        (-1, -1),
        (-1, 1),
        (1, -1),
        (1, 1),
    ]
    # ... that is irregular (no two corners mirror each other exactly).
    assert len({round(abs(v), 3) for v in pos[:, 0]}) == 4
    # Directions from the subject span 3-D (no light plane contains the optical axis).
    dirs = rig.nominal_light_directions()
    assert np.linalg.matrix_rank(dirs, tol=1e-3) == 3
    assert np.all(dirs[:, 2] > 0.9)
    assert rig.mm_per_pixel() == pytest.approx(2000.0 / rig.focal_px)


def test_rig_round_trip_json_and_toml(tmp_path):
    rig = default_rig()
    path = save_rig(rig, tmp_path / "rig.json")
    back = load_rig(path)
    np.testing.assert_array_equal(back.light_positions, rig.light_positions)
    assert back.to_dict() == rig.to_dict()
    toml = tmp_path / "rig.toml"
    toml.write_text(
        'name = "small"\nsubject_distance_m = 1.5\n[camera]\nimage_size = [320, 240]\nfocal_px = 900.0\n'
        "principal_point = [160.0, 120.0]\n"
        + "".join(
            f'[[lights]]\nid = "L{i}"\nposition_m = [{x}, {y}, 0.0]\n'
            for i, (x, y) in enumerate([(-1, 1), (1, 1), (0, -1)])
        )
    )
    small = load_rig(toml)
    assert small.name == "small" and small.n_lights == 3 and small.focal_px == 900.0
    np.testing.assert_array_equal(small.light_intensities, [1.0, 1.0, 1.0])


def test_rig_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="rig file not found"):
        load_rig(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text(
        json.dumps({"name": "x", "camera": {"image_size": [10, 10]}, "lights": [{"id": "a"}]})
    )
    with pytest.raises(ValueError, match="missing key 'focal_px'"):
        load_rig(bad)
    doc = default_rig().to_dict()
    doc["lights"] = doc["lights"][:2]
    bad.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="n_lights >= 3"):
        load_rig(bad)
    (tmp_path / "broken.json").write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_rig(tmp_path / "broken.json")
