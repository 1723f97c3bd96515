import numpy as np
import pytest

from capture import load_seitz, read_seitz_lights, read_tga
from reconstruct import find_sphere, sphere_light_directions, sphere_normals
from tests.conftest import require_dataset


@pytest.fixture(scope="module")
def seitz(datasets):
    return require_dataset(datasets, "seitz_psm")


def _write_tga(path, rgb, *, top_down, rle=False):
    h, w, _ = rgb.shape
    head = bytearray(18)
    head[2] = 10 if rle else 2
    head[12:14] = w.to_bytes(2, "little")
    head[14:16] = h.to_bytes(2, "little")
    head[16] = 24
    head[17] = 0x20 if top_down else 0
    rows = rgb if top_down else rgb[::-1]
    bgr = rows[:, :, ::-1].reshape(-1, 3)
    if rle:  # one raw packet per pixel: still valid run-length data
        body = b"".join(bytes([0]) + px.tobytes() for px in bgr)
    else:
        body = bgr.tobytes()
    path.write_bytes(bytes(head) + body)


@pytest.mark.parametrize("top_down", [True, False])
@pytest.mark.parametrize("rle", [True, False])
def test_read_tga_orientation_and_channels(tmp_path, top_down, rle):
    rgb = np.zeros((3, 4, 3), dtype=np.uint8)
    rgb[0, 0] = (255, 0, 0)  # top-left red
    rgb[2, 3] = (0, 0, 200)  # bottom-right blue
    f = tmp_path / "t.tga"
    _write_tga(f, rgb, top_down=top_down, rle=rle)
    np.testing.assert_array_equal(read_tga(f), rgb)


def test_read_tga_refuses_other_types(tmp_path):
    f = tmp_path / "x.tga"
    f.write_bytes(bytes([0, 1, 1] + [0] * 15))
    with pytest.raises(ValueError, match="unsupported TGA type"):
        read_tga(f)


def test_gray_sphere_frames_and_light_signs(seitz):
    g = load_seitz(seitz, "gray")
    assert g.frames.shape == (12, 340, 512) and g.frames.dtype == np.float32
    assert 0 < g.frames.max() <= 1 and g.normals is None
    lights = read_seitz_lights(seitz / "lights.txt")
    np.testing.assert_allclose(lights, g.light_directions)
    out = find_sphere(g.frames, mask=g.mask)
    n = sphere_normals(g.frames.shape[1:], out.center, out.radius * 0.97)
    est, _ = sphere_light_directions(g.frames, n, mask=g.mask)
    err = np.degrees(np.arccos(np.clip(np.sum(est * g.light_directions, axis=1), -1, 1)))
    # same axes (x right, y up, z toward the camera): a few degrees, not a mirror image
    assert err.mean() < 5 and err.max() < 10
    flipped = g.light_directions * [1, -1, 1]
    err_f = np.degrees(np.arccos(np.clip(np.sum(est * flipped, axis=1), -1, 1)))
    assert err_f.mean() > 3 * err.mean()


def test_objects_load_with_masks(seitz):
    for name in ("cat", "horse", "buddha"):
        s = load_seitz(seitz, name)
        assert s.frames.shape[0] == 12 and s.mask.shape == s.frames.shape[1:]
        assert 0.05 < s.mask.mean() < 0.9
    with pytest.raises(FileNotFoundError, match="no object folder"):
        load_seitz(seitz, "unicorn")
