"""Writing reconstructions: meshes (PLY, OBJ) and height maps (npz, 16-bit, false colour, relief).

Every writer goes through a temporary file in the target folder and renames it into
place, so that an interrupted write never leaves a partial file under the final name.
"""

from __future__ import annotations

import contextlib
import io
import os
from pathlib import Path

import numpy as np

from facebooth.outputs._images import false_colour, write_png
from reconstruct import Mesh, height_to_mesh

__all__ = [
    "export_height",
    "export_surface",
    "height_to_uint16",
    "shaded_relief",
    "write_height_npz",
    "write_obj",
    "write_ply",
]


@contextlib.contextmanager
def _atomic(path, mode="wb"):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.part")
    try:
        with open(tmp, mode) as fh:
            yield fh
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_ply(path, mesh: Mesh, *, binary=True) -> Path:
    """Write ``mesh`` as PLY with vertex normals and (if any) colours.

    ``binary`` selects ``binary_little_endian`` (default) or ``ascii``. Vertices and
    normals are float32, colours uchar, faces a uchar count and int32 indices.
    """
    n, m = len(mesh.vertices), len(mesh.faces)
    has_colour = mesh.colours is not None
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment facebooth mesh: mm, x right, y up, z toward the camera",
        f"element vertex {n}",
        "property float x",
        "property float y",
        "property float z",
        "property float nx",
        "property float ny",
        "property float nz",
    ]
    if has_colour:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header += [f"element face {m}", "property list uchar int vertex_indices", "end_header"]
    head = ("\n".join(header) + "\n").encode("ascii")
    fields = [("p", "<f4", (3,)), ("n", "<f4", (3,))]
    if has_colour:
        fields.append(("c", "u1", (3,)))
    vert = np.empty(n, dtype=fields)
    vert["p"] = mesh.vertices
    vert["n"] = mesh.normals
    if has_colour:
        vert["c"] = mesh.colours
    with _atomic(path) as fh:
        fh.write(head)
        if binary:
            fh.write(vert.tobytes())
            face = np.empty(m, dtype=[("k", "u1"), ("i", "<i4", (3,))])
            face["k"] = 3
            face["i"] = mesh.faces
            fh.write(face.tobytes())
        else:
            buf = io.StringIO()
            cols = [mesh.vertices.astype(np.float64), mesh.normals.astype(np.float64)]
            fmt = "%.6g %.6g %.6g %.6g %.6g %.6g"
            if has_colour:
                cols.append(mesh.colours.astype(np.float64))
                fmt += " %d %d %d"
            np.savetxt(buf, np.hstack(cols), fmt=fmt)
            np.savetxt(buf, np.hstack([np.full((m, 1), 3), mesh.faces]), fmt="%d")
            fh.write(buf.getvalue().encode("ascii"))
    return Path(path)


def write_obj(path, mesh: Mesh) -> Path:
    """Write ``mesh`` as Wavefront OBJ with vertex normals (``vn``).

    Colours, if any, follow the positions on each ``v`` line as three numbers in
    [0, 1] (the common vertex-colour extension read by MeshLab and Blender). Faces
    reference a vertex and its normal (``f a//a b//b c//c``, 1-based).
    """
    buf = io.StringIO()
    buf.write("# facebooth mesh: mm, x right, y up, z toward the camera\n")
    if mesh.colours is not None:
        v = np.hstack([mesh.vertices, mesh.colours / 255.0])
        np.savetxt(buf, v, fmt="v %.6g %.6g %.6g %.4f %.4f %.4f")
    else:
        np.savetxt(buf, mesh.vertices, fmt="v %.6g %.6g %.6g")
    np.savetxt(buf, mesh.normals, fmt="vn %.6g %.6g %.6g")
    f = mesh.faces.astype(np.int64) + 1
    np.savetxt(buf, np.repeat(f, 2, axis=1), fmt="f %d//%d %d//%d %d//%d")
    with _atomic(path) as fh:
        fh.write(buf.getvalue().encode("ascii"))
    return Path(path)


def write_height_npz(path, height_mm, *, mm_per_pixel=None, **extra) -> Path:
    """Save a height map (mm, NaN for no value) with its mask and metadata as npz."""
    height = np.asarray(height_mm, dtype=np.float32)
    payload = {"height_mm": height, "mask": np.isfinite(height)}
    if mm_per_pixel is not None:
        payload["mm_per_pixel"] = np.float64(mm_per_pixel)
    payload.update({k: np.asarray(v) for k, v in extra.items() if v is not None})
    with _atomic(path) as fh:
        np.savez_compressed(fh, **payload)
    return Path(path)


def height_to_uint16(height_mm):
    """Encode a height map as 16-bit: finite range to 1..65535, 0 for no value.

    Returns
    -------
    image : ndarray of shape (H, W), uint16
    lo, hi : float
        The heights (mm) of codes 1 and 65535: ``h = lo + (code - 1) * (hi - lo) / 65534``.
    """
    h = np.asarray(height_mm, dtype=np.float64)
    finite = np.isfinite(h)
    out = np.zeros(h.shape, dtype=np.uint16)
    if not finite.any():
        return out, float("nan"), float("nan")
    lo, hi = float(h[finite].min()), float(h[finite].max())
    scale = 65534.0 / (hi - lo) if hi > lo else 0.0
    out[finite] = np.round((h[finite] - lo) * scale + 1.0).astype(np.uint16)
    return out, lo, hi


def shaded_relief(height_mm, *, mm_per_pixel=1.0, light=(-1.0, 1.0, 1.5)):
    """Grey shaded relief of a height map: Lambertian shading of its own normals.

    Parameters
    ----------
    height_mm : ndarray of shape (H, W)
        Height toward the camera (mm), NaN for no value.
    mm_per_pixel : float
        Pixel size, so that the slopes are true.
    light : tuple of 3 floats
        Light direction (x right, y up, z toward the camera); default from the upper
        left, as cartographers do.

    Returns
    -------
    ndarray of shape (H, W), uint8
        Black where the height is NaN.
    """
    h = np.asarray(height_mm, dtype=np.float64)
    d_row, d_col = np.gradient(h, mm_per_pixel)
    dzdx, dzdy = d_col, -d_row
    n = np.stack([-dzdx, -dzdy, np.ones_like(h)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    s = np.asarray(light, dtype=np.float64)
    s = s / np.linalg.norm(s)
    shade = np.clip(n @ s, 0.0, 1.0)
    # np.gradient gives NaN next to a missing pixel: those pixels stay black too
    img = np.zeros(h.shape, dtype=np.uint8)
    ok = np.isfinite(shade)
    img[ok] = np.round(30 + 225 * shade[ok]).astype(np.uint8)
    return img


def export_height(out_dir, height_mm, *, mm_per_pixel=None, prefix="height", **extra):
    """Write a height map four ways and return the paths.

    Files: ``{prefix}.npz`` (exact values, mask, metadata and the 16-bit scale),
    ``{prefix}_16bit.png`` (see :func:`height_to_uint16`), ``{prefix}_false_colour.png``
    and ``{prefix}_relief.png``.
    """
    out_dir = Path(out_dir)
    code, lo, hi = height_to_uint16(height_mm)
    paths = {
        "npz": write_height_npz(
            out_dir / f"{prefix}.npz",
            height_mm,
            mm_per_pixel=mm_per_pixel,
            png16_lo_mm=lo,
            png16_hi_mm=hi,
            **extra,
        ),
        "png16": write_png(out_dir / f"{prefix}_16bit.png", code),
        "false_colour": write_png(out_dir / f"{prefix}_false_colour.png", false_colour(height_mm)),
        "relief": write_png(
            out_dir / f"{prefix}_relief.png",
            shaded_relief(height_mm, mm_per_pixel=1.0 if mm_per_pixel is None else mm_per_pixel),
        ),
    }
    return paths


def export_surface(
    out_dir,
    height_mm,
    *,
    mm_per_pixel,
    normals=None,
    albedo=None,
    max_edge_mm=None,
    prefix="height",
    mesh_name="mesh",
    binary_ply=True,
):
    """Write a reconstruction's height map (see :func:`export_height`) and its mesh.

    Parameters
    ----------
    out_dir : path
        Output folder (created).
    height_mm : ndarray of shape (H, W)
        Height toward the camera in mm, NaN outside the surface.
    mm_per_pixel : float
        Pixel size at the subject.
    normals : ndarray of shape (H, W, 3), optional
        Vertex normals for the mesh (e.g. the photometric ones).
    albedo : ndarray of shape (H, W) or (H, W, 3), optional
        Vertex colours in [0, 1].
    max_edge_mm : float, optional
        Leave out triangles with a longer edge (depth jumps).

    Returns
    -------
    dict
        Paths by kind: ``npz``, ``png16``, ``false_colour``, ``relief``, ``ply``, ``obj``.
    """
    out_dir = Path(out_dir)
    paths = export_height(out_dir, height_mm, mm_per_pixel=mm_per_pixel, prefix=prefix)
    mesh = height_to_mesh(
        height_mm,
        mm_per_pixel=mm_per_pixel,
        normals=normals,
        albedo=albedo,
        max_edge_mm=max_edge_mm,
    )
    paths["ply"] = write_ply(out_dir / f"{mesh_name}.ply", mesh, binary=binary_ply)
    paths["obj"] = write_obj(out_dir / f"{mesh_name}.obj", mesh)
    return paths
