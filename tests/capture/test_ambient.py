"""Ambient subtraction: dark frame removed, clipped at zero, saturation marked."""

from __future__ import annotations

import numpy as np
import pytest

from capture import FrameSet, is_ambient_free, subtract_ambient


def _frameset(dark=True):
    rng = np.random.default_rng(1)
    ambient = rng.uniform(0.05, 0.1, size=(12, 16)).astype(np.float32)
    lit = rng.uniform(0.0, 0.5, size=(3, 12, 16)).astype(np.float32)
    lit[1, 2, 3] = 0.0  # no flash light here: noise makes frame - dark negative
    frames = lit + ambient
    frames[1, 2, 3] = ambient[2, 3] - 0.01
    frames[2, 5, 6] = 1.0  # saturated
    return FrameSet(
        frames=frames,
        dark=ambient if dark else None,
        light_ids=("L1", "L2", "L3"),
        dark_timestamp=0.03,
    ), lit


def test_subtract_ambient_values_clip_and_saturation():
    fs, lit = _frameset()
    out, sat = subtract_ambient(fs)
    assert out.dark is None
    assert out.frames.dtype == np.float32
    expected = np.maximum(fs.frames - fs.dark, 0.0)
    np.testing.assert_allclose(out.frames, expected, atol=1e-7)
    assert out.frames.min() == 0.0
    assert out.frames[1, 2, 3] == 0.0
    assert sat.shape == fs.frames.shape and sat.dtype == bool
    assert sat[2, 5, 6] and sat.sum() == 1
    rec = out.meta["ambient"]
    assert rec["subtracted"] is True
    assert rec["ambient_fraction"] == pytest.approx(fs.dark.mean() / fs.frames.mean(), rel=1e-5)
    assert rec["clipped_fraction"]["L2"] == pytest.approx(1 / (12 * 16))
    assert rec["saturated_fraction"]["L3"] == pytest.approx(1 / (12 * 16))
    assert is_ambient_free(out) and not is_ambient_free(fs)
    # Scaling everything by a constant scales the result.
    fs2 = fs.replace(frames=fs.frames * 0.5, dark=fs.dark * 0.5)
    np.testing.assert_allclose(subtract_ambient(fs2)[0].frames, 0.5 * out.frames, atol=1e-7)


def test_missing_dark_refused_unless_allowed():
    fs, _ = _frameset(dark=False)
    with pytest.raises(ValueError, match="no dark frame"):
        subtract_ambient(fs)
    out, _ = subtract_ambient(fs, allow_missing_dark=True)
    assert out.meta["ambient"]["subtracted"] is False
    assert "no dark frame" in out.meta["ambient"]["note"]
    np.testing.assert_array_equal(out.frames, fs.frames)


def test_twice_and_bad_options():
    fs, _ = _frameset()
    out, _ = subtract_ambient(fs)
    with pytest.raises(ValueError, match="already subtracted"):
        subtract_ambient(out, allow_missing_dark=True)
    with pytest.raises(ValueError, match=r"saturation_level must be a fraction"):
        subtract_ambient(fs, saturation_level=1.5)
    with pytest.raises(ValueError, match="frameset must be a FrameSet"):
        subtract_ambient(fs.frames)
