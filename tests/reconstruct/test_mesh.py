"""Meshes from height and depth maps."""

from __future__ import annotations

import numpy as np
import pytest

from reconstruct import Mesh, height_to_mesh


def face_normals(mesh):
    p = mesh.vertices[mesh.faces].astype(np.float64)
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def test_full_block_gives_two_triangles_facing_the_camera():
    mesh = height_to_mesh(np.zeros((2, 2)), mm_per_pixel=2.0)
    # pixels numbered row-major: 0=(0,0) 1=(0,1) 2=(1,0) 3=(1,1)
    np.testing.assert_array_equal(mesh.faces, [[0, 2, 1], [1, 2, 3]])
    np.testing.assert_allclose(face_normals(mesh), [[0, 0, 1], [0, 0, 1]])
    np.testing.assert_allclose(
        mesh.vertices, [[-1, 1, 0], [1, 1, 0], [-1, -1, 0], [1, -1, 0]]
    )  # x right, y up, centred, mm
    np.testing.assert_allclose(mesh.normals, np.tile([0, 0, 1], (4, 1)), atol=1e-7)


@pytest.mark.parametrize("missing", [(0, 0), (0, 1), (1, 0), (1, 1)])
def test_three_pixels_give_one_triangle_facing_the_camera(missing):
    h = np.zeros((2, 2))
    h[missing] = np.nan
    mesh = height_to_mesh(h)
    assert mesh.faces.shape == (1, 3)
    assert mesh.vertices.shape == (3, 3)
    np.testing.assert_allclose(face_normals(mesh), [[0, 0, 1]])


def test_l_shaped_mask_and_pixels():
    mask = np.array([[1, 0, 0], [1, 1, 1], [1, 1, 1]], bool)
    mesh = height_to_mesh(np.ones((3, 3)), mask)
    assert mesh.vertices.shape == (7, 3)
    # block (0,0) has 3 pixels -> 1; block (0,1) has 2 -> 0; the lower two are full -> 4
    assert mesh.faces.shape == (5, 3)
    np.testing.assert_array_equal(mesh.pixels[:, 0], [0, 1, 1, 1, 2, 2, 2])
    assert np.all(face_normals(mesh)[:, 2] > 0.999)


def test_tilted_plane_normals_and_given_normals():
    rows, cols = np.mgrid[0:5, 0:6].astype(float)
    s = 0.5
    height = 0.3 * (cols * s)  # rises toward +x
    mesh = height_to_mesh(height, mm_per_pixel=s)
    expected = np.array([-0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0)
    np.testing.assert_allclose(
        face_normals(mesh), np.tile(expected, (len(mesh.faces), 1)), atol=1e-6
    )
    np.testing.assert_allclose(mesh.normals, np.tile(expected, (30, 1)), atol=1e-6)
    given = np.zeros((5, 6, 3))
    given[..., 1] = 1.0
    given[0, 0] = np.nan
    mesh2 = height_to_mesh(height, mm_per_pixel=s, normals=given)
    np.testing.assert_allclose(mesh2.normals[1:], np.tile([0, 1, 0], (29, 1)))
    np.testing.assert_allclose(mesh2.normals[0], expected, atol=1e-6)  # NaN: computed one


def test_perspective_plane_lies_at_its_depth():
    k = np.array([[100.0, 0, 3.5], [0, 100.0, 2.5], [0, 0, 1]])
    depth = np.full((6, 8), 500.0)
    mesh = height_to_mesh(depth, intrinsics=k)
    np.testing.assert_allclose(mesh.vertices[:, 2], -500.0)
    # pixel (row 0, col 0) is up-left of the principal point: x < 0, y > 0
    np.testing.assert_allclose(mesh.vertices[0], [-3.5 * 5, 2.5 * 5, -500], rtol=1e-6)
    assert np.all(face_normals(mesh)[:, 2] > 0.999)


def test_albedo_colours_and_long_edges():
    h = np.zeros((3, 3))
    h[:, 2] = 50.0  # a jump between columns 1 and 2
    alb = np.full((3, 3), 0.5)
    mesh = height_to_mesh(h, albedo=alb, max_edge_mm=5.0)
    assert mesh.faces.shape == (4, 3)  # only the blocks between columns 0 and 1
    np.testing.assert_array_equal(mesh.colours, np.full((9, 3), 128, np.uint8))


def test_errors():
    with pytest.raises(ValueError, match="height_mm must be a 2-D array"):
        height_to_mesh(np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match="mm_per_pixel must be a positive number"):
        height_to_mesh(np.zeros((2, 2)), mm_per_pixel=0)
    with pytest.raises(ValueError, match=r"albedo must have shape \(2, 2\)"):
        height_to_mesh(np.zeros((2, 2)), albedo=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="faces must index vertices"):
        Mesh(np.zeros((2, 3)), np.array([[0, 1, 2]]), np.zeros((2, 3)), None, np.zeros((2, 2)))
