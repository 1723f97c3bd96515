"""Triangle meshes from height or depth maps, as plain arrays.

Axes: x to the image's right, y up, z toward the camera (row index grows downward, so
y = -row). Vertices are in mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from _checks import check_array, check_mask, check_normals

__all__ = ["Mesh", "height_to_mesh"]


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh over the pixels of a map.

    Attributes
    ----------
    vertices : ndarray of shape (n_vertices, 3), float32
        Positions in mm (x right, y up, z toward the camera).
    faces : ndarray of shape (n_faces, 3), int32
        Vertex indices, counter-clockwise seen from the camera (their normals point
        toward +z where the surface faces the camera).
    normals : ndarray of shape (n_vertices, 3), float32
        Unit vertex normals.
    colours : ndarray of shape (n_vertices, 3), uint8, or None
        RGB colour per vertex (from the albedo), if any.
    pixels : ndarray of shape (n_vertices, 2), int32
        (row, column) of the pixel each vertex comes from.
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    colours: np.ndarray | None
    pixels: np.ndarray

    def __post_init__(self):
        n = self.vertices.shape[0]
        if self.vertices.shape != (n, 3):
            raise ValueError(f"vertices must have shape (n, 3); got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"faces must have shape (m, 3); got {self.faces.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= n):
            raise ValueError(f"faces must index vertices 0..{n - 1}")
        if self.normals.shape != (n, 3):
            raise ValueError(f"normals must have shape ({n}, 3); got {self.normals.shape}")
        if self.colours is not None and self.colours.shape != (n, 3):
            raise ValueError(f"colours must have shape ({n}, 3); got {self.colours.shape}")


def _faces(index):
    """Triangles over the 2x2 blocks of valid pixels (two per full block, one per 3)."""
    a, b = index[:-1, :-1], index[:-1, 1:]
    c, d = index[1:, :-1], index[1:, 1:]
    va, vb, vc, vd = a >= 0, b >= 0, c >= 0, d >= 0
    tris = []
    full = va & vb & vc & vd
    tris.append(np.stack([a[full], c[full], b[full]], axis=1))
    tris.append(np.stack([b[full], c[full], d[full]], axis=1))
    three = (va.astype(int) + vb + vc + vd) == 3
    for missing, (p, q, r) in (
        (~va, (b, c, d)),
        (~vb, (a, c, d)),
        (~vc, (a, d, b)),
        (~vd, (a, c, b)),
    ):
        sel = three & missing
        tris.append(np.stack([p[sel], q[sel], r[sel]], axis=1))
    return np.concatenate(tris, axis=0).astype(np.int32)


def _face_normal_average(vertices, faces):
    """Area-weighted vertex normals of a triangle mesh."""
    p0, p1, p2 = (vertices[faces[:, k]].astype(np.float64) for k in range(3))
    fn = np.cross(p1 - p0, p2 - p0)  # length = twice the area
    vn = np.zeros(vertices.shape, dtype=np.float64)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    length = np.linalg.norm(vn, axis=1, keepdims=True)
    vn = np.where(length > 0, vn / np.where(length > 0, length, 1.0), [0.0, 0.0, 1.0])
    return vn


def height_to_mesh(
    height_mm,
    mask=None,
    *,
    mm_per_pixel=1.0,
    intrinsics=None,
    normals=None,
    albedo=None,
    max_edge_mm=None,
):
    """Build a triangle mesh over the masked pixels of a height or depth map.

    Parameters
    ----------
    height_mm : ndarray of shape (H, W)
        Orthographic height toward the camera in mm, or (with ``intrinsics``) depth
        along the optical axis in mm. NaN pixels are left out.
    mask : ndarray of shape (H, W), bool, optional
        Pixels to use (default: every finite pixel).
    mm_per_pixel : float
        Orthographic pixel size; vertex (row, col) goes to
        ``x = (col - (W - 1)/2) * s``, ``y = -(row - (H - 1)/2) * s``, ``z = height``.
    intrinsics : ndarray of shape (3, 3), optional
        Camera matrix; then the vertex is ``depth * (X, -Y, -1)`` with
        ``(X, Y, 1) = K^-1 (col, row, 1)`` (the camera at the origin looks along -z).
    normals : ndarray of shape (H, W, 3), optional
        Vertex normals to use (e.g. the photometric ones); default: area-weighted
        normals of the triangles. Pixels with a NaN normal get the computed one.
    albedo : ndarray of shape (H, W) or (H, W, 3), optional
        Reflectance in [0, 1] (values above 1 are clipped), stored as 8-bit colour.
    max_edge_mm : float, optional
        Leave out triangles with an edge longer than this (depth jumps).

    Returns
    -------
    Mesh
    """
    h_map = check_array("height_mm", height_mm, ndim=2).astype(np.float64)
    shape = h_map.shape
    mask = check_mask("mask", mask, shape) & np.isfinite(h_map)
    if not np.isfinite(mm_per_pixel) or mm_per_pixel <= 0:
        raise ValueError(f"mm_per_pixel must be a positive number; got {mm_per_pixel}")
    rows, cols = np.nonzero(mask)
    index = np.full(shape, -1, dtype=np.int64)
    index[rows, cols] = np.arange(rows.size)
    hv = h_map[rows, cols]
    if intrinsics is None:
        hh, ww = shape
        verts = np.stack(
            [(cols - (ww - 1) / 2) * mm_per_pixel, -(rows - (hh - 1) / 2) * mm_per_pixel, hv],
            axis=1,
        )
    else:
        k = check_array("intrinsics", intrinsics, shape=(3, 3), finite=True, dtype=np.float64)
        kinv = np.linalg.inv(k)
        pix = np.stack([cols, rows, np.ones_like(cols)], axis=0).astype(np.float64)
        ray = kinv @ pix
        ray = ray / ray[2]
        verts = np.stack([hv * ray[0], -hv * ray[1], -hv], axis=1)
    faces = _faces(index)
    if max_edge_mm is not None and faces.size:
        p = verts[faces]
        lengths = np.linalg.norm(p - np.roll(p, 1, axis=1), axis=2)
        faces = faces[np.all(lengths <= max_edge_mm, axis=1)]
    vn = _face_normal_average(verts, faces)
    if normals is not None:
        given = check_normals("normals", normals)
        if given.shape[:2] != shape:
            raise ValueError(f"normals must have shape {shape + (3,)}; got {given.shape}")
        g = given[rows, cols].astype(np.float64)
        ok = np.all(np.isfinite(g), axis=1)
        length = np.linalg.norm(g, axis=1)
        ok &= length > 0
        vn[ok] = g[ok] / length[ok, None]
    colours = None
    if albedo is not None:
        alb = check_array("albedo", albedo, ndim=(2, 3)).astype(np.float64)
        if alb.shape[:2] != shape or (alb.ndim == 3 and alb.shape[2] != 3):
            raise ValueError(f"albedo must have shape {shape} or {shape + (3,)}; got {alb.shape}")
        a = alb[rows, cols]
        if a.ndim == 1:
            a = np.repeat(a[:, None], 3, axis=1)
        colours = np.round(np.clip(np.nan_to_num(a, nan=0.0), 0, 1) * 255).astype(np.uint8)
    return Mesh(
        vertices=verts.astype(np.float32),
        faces=faces,
        normals=vn.astype(np.float32),
        colours=colours,
        pixels=np.stack([rows, cols], axis=1).astype(np.int32),
    )
