"""Mesh and height-map writers: read the files back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facebooth.outputs._export import (
    export_height,
    height_to_uint16,
    shaded_relief,
    write_obj,
    write_ply,
)
from reconstruct import height_to_mesh


def small_mesh(colour=True):
    h = np.arange(12, dtype=float).reshape(3, 4)
    h[0, 0] = np.nan
    alb = np.linspace(0, 1, 12).reshape(3, 4) if colour else None
    return height_to_mesh(h, mm_per_pixel=0.5, albedo=alb)


def read_ply(path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    m = int(next(line for line in header if line.startswith("element face")).split()[-1])
    colour = any("red" in line for line in header)
    body = data[end:]
    if "format binary_little_endian 1.0" in header:
        fields = [("p", "<f4", (3,)), ("n", "<f4", (3,))] + ([("c", "u1", (3,))] if colour else [])
        vdt = np.dtype(fields)
        vert = np.frombuffer(body[: n * vdt.itemsize], dtype=vdt)
        face = np.frombuffer(body[n * vdt.itemsize :], dtype=[("k", "u1"), ("i", "<i4", (3,))])
        assert len(face) == m and np.all(face["k"] == 3)
        return vert["p"], vert["n"], vert["c"] if colour else None, face["i"]
    rows = body.decode("ascii").splitlines()
    v = np.array([r.split() for r in rows[:n]], dtype=float)
    f = np.array([r.split() for r in rows[n : n + m]], dtype=int)
    assert np.all(f[:, 0] == 3)
    return v[:, :3], v[:, 3:6], v[:, 6:9] if colour else None, f[:, 1:]


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
    mesh = small_mesh()
    path = write_ply(tmp_path / "m.ply", mesh, binary=binary)
    p, n, c, f = read_ply(path)
    np.testing.assert_allclose(p, mesh.vertices, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(n, mesh.normals, atol=1e-5)
    np.testing.assert_array_equal(c, mesh.colours)
    np.testing.assert_array_equal(f, mesh.faces)
    assert [q.name for q in tmp_path.iterdir()] == ["m.ply"]  # no temporary file left


def test_ply_without_colour(tmp_path):
    mesh = small_mesh(colour=False)
    p, _, c, f = read_ply(write_ply(tmp_path / "m.ply", mesh))
    assert c is None and len(p) == 11 and len(f) == len(mesh.faces)


def test_obj_round_trip(tmp_path):
    mesh = small_mesh()
    lines = write_obj(tmp_path / "m.obj", mesh).read_text().splitlines()
    v = np.array([ln.split()[1:] for ln in lines if ln.startswith("v ")], dtype=float)
    vn = np.array([ln.split()[1:] for ln in lines if ln.startswith("vn ")], dtype=float)
    f = [ln.split()[1:] for ln in lines if ln.startswith("f ")]
    np.testing.assert_allclose(v[:, :3], mesh.vertices, atol=1e-5)
    np.testing.assert_allclose(v[:, 3:] * 255, mesh.colours, atol=0.02)
    np.testing.assert_allclose(vn, mesh.normals, atol=1e-5)
    idx = np.array([[int(t.split("//")[0]) for t in face] for face in f])
    np.testing.assert_array_equal(idx - 1, mesh.faces)


def test_uint16_encoding_is_invertible_to_its_step():
    h = np.array([[np.nan, 0.0], [10.0, 2.5]])
    code, lo, hi = height_to_uint16(h)
    assert code[0, 0] == 0 and code[0, 1] == 1 and code[1, 0] == 65535
    back = lo + (code[1, 1] - 1.0) * (hi - lo) / 65534
    assert abs(back - 2.5) <= (hi - lo) / 65534


def test_shaded_relief_lights_slopes_facing_the_light():
    rows, cols = np.mgrid[0:20, 0:20].astype(float)
    facing = 0.5 * cols  # rises to the right: its normal leans left, toward the light
    away = -0.5 * cols
    assert int(shaded_relief(facing)[10, 10]) > int(shaded_relief(away)[10, 10]) + 50


def test_export_height_writes_all_four(tmp_path):
    h = np.full((8, 9), np.nan)
    h[2:6, 2:7] = np.linspace(0, 4, 20).reshape(4, 5)
    paths = export_height(tmp_path / "out", h, mm_per_pixel=0.4)
    with np.load(paths["npz"]) as z:
        np.testing.assert_array_equal(z["height_mm"], h.astype(np.float32))
        np.testing.assert_array_equal(z["mask"], np.isfinite(h))
        assert float(z["mm_per_pixel"]) == 0.4
        lo, hi = float(z["png16_lo_mm"]), float(z["png16_hi_mm"])
    code = cv2.imread(str(paths["png16"]), cv2.IMREAD_UNCHANGED)
    assert code.dtype == np.uint16 and code.shape == h.shape
    decoded = np.where(code > 0, lo + (code - 1.0) * (hi - lo) / 65534, np.nan)
    np.testing.assert_allclose(decoded, h, atol=1e-3, equal_nan=True)
    for key in ("false_colour", "relief"):
        img = cv2.imread(str(paths[key]), cv2.IMREAD_UNCHANGED)
        assert img.shape[:2] == h.shape and img.dtype == np.uint8


def test_export_surface_writes_height_and_mesh(tmp_path):
    from facebooth.outputs._export import export_surface

    h = np.full((6, 7), np.nan)
    h[1:5, 1:6] = 3.0
    alb = np.full((6, 7), 0.25)
    paths = export_surface(tmp_path, h, mm_per_pixel=0.8, albedo=alb)
    assert set(paths) == {"npz", "png16", "false_colour", "relief", "ply", "obj"}
    p, n, c, f = read_ply(paths["ply"])
    assert len(p) == 20 and len(f) == 2 * 3 * 4
    np.testing.assert_allclose(p[:, 2], 3.0)
    np.testing.assert_array_equal(c, np.full((20, 3), 64, np.uint8))
    assert sorted(q.name for q in tmp_path.iterdir() if q.name.startswith(".")) == []
