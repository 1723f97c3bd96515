"""The synthetic booth's wider pose and expression variation between passes."""

import numpy as np
import pytest

from capture import SyntheticBooth, check_variation
from capture._synth import POSE_PITCH_DEG, POSE_YAW_DEG


def test_variation_names_are_checked():
    assert check_variation("expression, pose") == {"expression", "pose"}
    assert check_variation(()) == frozenset()
    with pytest.raises(ValueError, match="variation must be names from .* got smile"):
        check_variation("pose,smile")
    with pytest.raises(ValueError, match="variation must be names"):
        SyntheticBooth(variation=[1])


def test_pose_variation_widens_the_head_turns_and_changes_nothing_else():
    plain, varied = SyntheticBooth(seed=4), SyntheticBooth(seed=4, variation="pose")
    yaws, pitches = [], []
    for subject in range(60):
        for session in range(3):
            a = plain.session_parameters(subject, session)
            b = varied.session_parameters(subject, session)
            assert abs(a["yaw"]) <= 10 and abs(a["pitch"]) <= 10
            yaws.append(b["yaw"])
            pitches.append(b["pitch"])
            # the default draws are unchanged: a booth without variation renders as before
            same = {k: v for k, v in a.items() if k not in ("yaw", "pitch")}
            assert same == {k: v for k, v in b.items() if k not in ("yaw", "pitch")}
    yaws, pitches = np.abs(yaws), np.abs(pitches)
    assert yaws.max() <= POSE_YAW_DEG and pitches.max() <= POSE_PITCH_DEG
    # uniform on [-20, 20]: half the passes turn further than the default 10 degrees
    assert 0.35 < np.mean(yaws > 10) < 0.65


def test_surrey_blendshapes_move_the_face(datasets):
    from tests.conftest import require_dataset

    folder = require_dataset(datasets, "sfm_face_model")
    booth = SyntheticBooth(seed=2, face_model=folder, variation="expression")
    weights = booth.session_parameters(0, 1)["expression"]["blendshapes"]
    assert len(weights) == booth.pca.expressions.shape[0] and max(weights) <= 0.7
    identity = booth.identity(0)
    neutral = booth.pca.with_expression(identity, np.zeros(len(weights)))
    np.testing.assert_allclose(neutral.mesh_height, identity.mesh_height, equal_nan=True)
    surprise = np.zeros(len(weights))
    surprise[list(booth.pca.expression_names).index("surprise")] = 1.0
    moved = booth.pca.with_expression(identity, surprise)
    change = np.abs(moved.mesh_height - identity.mesh_height)
    assert np.nanmax(change) > 5.0  # the jaw drops by centimetres at full weight
    with pytest.raises(ValueError, match="expression weights must have shape"):
        booth.pca.with_expression(identity, [0.1, 0.2])
