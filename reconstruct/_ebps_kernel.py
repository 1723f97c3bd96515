"""The compiled EBPS kernels: frames in, normals, albedo and residual out, in one pass.

The pixel kernel reads the frames where they lie (``(m, H, W)``, any strides, float32
or float64), decides which pixels are lit and, for each one:

1. normalises the observation ``S`` into the signature ``s`` and projects it on the 2-D
   chart of the signature surface (its two principal directions);
2. takes a table entry to start from. ``search="seeded"``: the precomputed chart-nearest
   entry of the query's fine chart cell, except in *ambiguous* cells (where entries of
   very different normals project close together: the fold near the horizon), which
   get the exact search. ``search="exact"``: the exact nearest entry everywhere — a
   descent of the table's neighbour graph from the seed while a neighbour's signature
   is closer, then one certifying scan: any entry closer than the best distance ``d``
   projects within ``d`` of the query in the chart (its rows are orthonormal), so
   scanning the coarse cells that cover the square of half-width ``d`` around the
   query (row by row, over contiguous runs of entries sorted by cell) finds it;
   ``max_ring`` caps that square's half-width in cells (approximate beyond);
3. refines with the precomputed affine Gauss-Newton step of the entry
   (``delta = pinv(J_k) (s - t_k)``), and ``n_steps - 1`` more steps, each from the
   entry of the current normal (the nearest entry of its cell in a precomputed grid
   over the normal's (x, y): the nearest entry or a neighbour of it);
4. with near lights (everywhere, or only in a near region such as the face), corrects
   ``S`` for the light falloff and the rotation of each light's direction between the
   calibration sphere and the pixel's 3-D point (``reconstruct._nearlight``): the first
   round at the start entry of step 2, each later one at the entry of the current
   normal (as in step 3), each followed by the affine step from that entry.

How it is made fast (single-threaded, on purpose: it is compared with one-thread BLAS):

- one kernel is compiled per light count ``m`` (:func:`get_kernel`: the count is the
  length of a tuple argument, part of the compiled type), so every loop over the
  lights has a constant trip count and unrolls;
- the loops over a run index views of it from 0, light by light where the lights
  are an axis: an index numba cannot prove non-negative gets a wraparound test
  (``i < 0 ? i + n : i``), which turns a run of loads into gathers and costs a select
  per access, and a view of several lights has a runtime stride; the table entries
  are unsigned for the same reason. With at most four arrays per loop, so that the
  vectoriser can check their overlap (together about 15 % of the far-light look-up);
- it works on runs of ``CHUNK`` pixels of a row in stages: (a) read, count lit frames,
  validity; (b) near-light falloff; (c) unit signature and chart cell, a branch-free
  loop over the pixels that LLVM vectorises (four pixels per AVX2 instruction); (d)
  seed entry (a vectorised gather) and, in ambiguous cells, the exact search; (e) the
  refinement. Split this way the chain of dependent divisions, square roots and table
  loads of one pixel no longer stalls the next one;
- the default far-light step (e) runs branch-free over runs of pixels that are (nearly)
  all valid: whether a step is clipped to ``max_step`` is a select, not a branch (that
  branch was mispredicted often enough to cost a quarter of the kernel's time); runs
  with many invalid pixels (a mask) and the near-light corrections and extra steps go
  through the general per-pixel loop;
- the working precision is the frames': float32 frames (the booth's) are computed in
  float32, with float32 copies of the table's records and chart, so that the vector
  stages (b) and (c) take eight pixels per instruction instead of four and a record is
  half the memory (the booth's normal stage became about 15 % faster); float64 frames
  in float64, as before. Only the certifying exact search of step 2 stays in float64
  (it compares near-equal dot products). The float32 outputs differ from the float64
  ones by rounding: at most 5e-5 deg on the tests' spheres, four orders of magnitude
  under the look-up's error budget. Literals are written ``np.float32(c)`` with ``c``
  exact in float32 so that they do not promote float32 arithmetic to float64 (and
  leave float64 arithmetic unchanged);
- the per-entry record read by (e) holds only what the far-light step needs, packed in
  the order it is read (``RECORD_FIELDS``), 256 bytes (float64) per entry for 4 lights;
  the normals the descents read are a separate array, and so is the near-light record
  of each entry (per light: a torque vector, the inverse squared distance from the
  entry's sphere point to the light and ``L(n)``; see :func:`_near_correct`), computed
  once per light geometry so that a corrected pixel needs no square root for the
  sphere's side.

Every stage does the same floating-point operations in the same order as the
one-function kernel it replaced (outputs checked bitwise equal on the bench's
walkers, far and near, seeded and exact, when it replaced it). The kernels are compiled
with floating-point contraction allowed (``fastmath={"contract"}``): a multiply and an
add become one fused instruction, rounded once, which made the far-light look-up about
15 % faster; nothing else of fast-math (no reassociation, NaN and infinity kept).

:func:`get_scan_kernel` compiles the depth scan of :func:`reconstruct.estimate_distance`:
the near-light look-up of a few hundred pixels at each of its candidate depths and the
median residual of each, in one call.

:func:`get_threshold_kernel` compiles the pass of
:func:`reconstruct._ebps.default_dark_threshold`: the per-pixel maximum over the frames,
keeping only the largest values (a bounded min-heap), from which the percentile's two
order statistics are read exactly.

They compile on first call (never at import) and numba keeps the machine code in its disk cache, which a new process loads
(about 0.3 s with numba's start-up, instead of about 6 s of compilation): they are
module-level functions, see :func:`_jit`. The numpy references are the brute-force path
of :meth:`reconstruct.SignatureTable.lookup` and ``reconstruct._nearlight``.
"""

from __future__ import annotations

import functools

import numba
import numpy as np

CHUNK = 512  # pixels of a row per stage: the stage buffers stay in the L1/L2 cache

# Fields of an entry's record, in order, with their sizes for m lights:
# signature t (m), pinv of the tangent Jacobian (2 x m, row-major), normal (3),
# tangents e1, e2 (2 x 3), tangent Jacobian of the signature (its 2 columns, m each),
# ||L(n)|| (1) and its tangent gradient (2).
RECORD_FIELDS = (
    ("signature", 1, 0),
    ("pinv", 2, 0),
    ("normal", 0, 3),
    ("tangents", 0, 6),
    ("jacobian", 2, 0),
    ("lnorm", 0, 1),
    ("lnorm_gradient", 0, 2),
)  # (name, multiple of m, constant): the field's size is multiple * m + constant

_OPTS = {"cache": True, "nogil": True, "error_model": "numpy", "fastmath": {"contract"}}

_PIXEL_KERNELS: dict = {}
_SCAN_KERNELS: dict = {}


def record_offsets(m: int) -> dict:
    """Offset of each field of ``RECORD_FIELDS`` for ``m`` lights, and ``"size"``."""
    out = {}
    o = 0
    for name, per_light, const in RECORD_FIELDS:
        out[name] = o
        o += per_light * m + const
    out["size"] = o
    return out


def get_kernel(m: int):
    """The compiled pixel kernel for ``m`` lights (compiled on first call; cached on disk).

    Returns a callable taking the arguments of ``_pixel_kernel`` after ``lights``.
    """
    m = int(m)
    if m not in _PIXEL_KERNELS:
        _jit()
        off = record_offsets(m)
        fields = ("pinv", "normal", "tangents", "jacobian", "lnorm")
        if _offsets.py_func(m) != tuple(off[f] for f in fields):
            raise AssertionError("the kernel's record offsets disagree with RECORD_FIELDS")
        _PIXEL_KERNELS[m] = functools.partial(_pixel_kernel, (0,) * m)
    return _PIXEL_KERNELS[m]


def get_scan_kernel(m: int):
    """The compiled depth scan for ``m`` lights (see :func:`_scan_kernel`)."""
    m = int(m)
    if m not in _SCAN_KERNELS:
        get_kernel(m)
        _SCAN_KERNELS[m] = functools.partial(_scan_kernel, (0,) * m)
    return _SCAN_KERNELS[m]


def get_threshold_kernel():
    """The per-pixel-maximum kernel of the dark threshold (compiled on first call)."""
    _jit()
    return _top_peaks


@functools.cache
def _jit():
    """Replace the kernels below by their numba dispatchers, in this module's namespace.

    They stay plain functions until a kernel is asked for; nothing compiles here (a
    dispatcher compiles on its first call). They are module-level functions, not closures, because numba's disk cache
    keys a closure by its pickled cell contents, and a captured dispatcher pickles with
    a new identifier in every process: the cache never hit, each process recompiled the
    pixel kernel (about 6 s) and added a cache file. Calls between the kernels resolve
    through this namespace, hence the replacement in place.
    """
    g = globals()
    for f in _INLINED:
        g[f.__name__] = numba.njit(inline="always", **_OPTS)(f)
    for f in (_pixel_kernel, _scan_kernel, _top_peaks):
        g[f.__name__] = numba.njit(**_OPTS)(f)


def _offsets(m):
    """Offsets of the pinv, normal, tangents, Jacobian and ``||L||`` fields (m lights)."""
    return m, 3 * m, 3 * m + 3, 3 * m + 9, 5 * m + 9


def _dot_sig(m, s, sig, k):
    d = 0.0
    for j in range(m):
        d += s[j] * sig[k, j]
    return d


def _nearest_exact(m, s, seed, chart, origin, cell, gy, gx, starts, sig, nbr, max_ring):
    """Exact nearest entry (sorted index) to the unit signature ``s``."""
    k = seed
    best = _dot_sig(m, s, sig, k)
    n_nbr = nbr.shape[1]
    for _ in range(1024):
        bk = -1
        for q in range(n_nbr):
            j = nbr[k, q]
            d = _dot_sig(m, s, sig, j)
            if d > best:
                best = d
                bk = j
        if bk < 0:
            break
        k = bk
    u = 0.0
    v = 0.0
    for j in range(m):
        u += chart[0, j] * s[j]
        v += chart[1, j] * s[j]
    fx = (u - origin[0]) / cell
    fy = (v - origin[1]) / cell
    half = np.sqrt(max(2.0 - 2.0 * best, 0.0)) / cell
    cx = min(max(int(np.floor(fx)), 0), gx - 1)
    cy = min(max(int(np.floor(fy)), 0), gy - 1)
    c0 = min(max(int(np.floor(fx - half)), 0), gx - 1)
    c1 = min(max(int(np.floor(fx + half)), 0), gx - 1)
    r0 = min(max(int(np.floor(fy - half)), 0), gy - 1)
    r1 = min(max(int(np.floor(fy + half)), 0), gy - 1)
    if max_ring >= 0:
        c0 = max(c0, cx - max_ring)
        c1 = min(c1, cx + max_ring)
        r0 = max(r0, cy - max_ring)
        r1 = min(r1, cy + max_ring)
    for row in range(r0, r1 + 1):
        a = starts[row * gx + c0]
        b = starts[row * gx + c1 + 1]
        for q in range(a, b):
            d = _dot_sig(m, s, sig, q)
            if d > best:
                best = d
                k = q
    return k


def _entry_of_normal(nx, ny, n_cells, n_seed):
    """The entry of a unit normal: that of its cell of the normal grid.

    The grid's cells are half a table spacing wide and hold the entry nearest their
    centre: the normal's nearest entry or a neighbour of it, as good a linearisation
    point for the affine step (the first round starts from a chart seed, which is not
    the exact nearest either). A descent to the exact nearest entry cost a fifth of
    the distance scan and did not change its normals (2.21 / 2.18 deg on 12 walkers of
    two booth seeds, against 2.21 / 2.18 with it).
    """
    ix = min(max(int((nx + 1.0) * 0.5 * n_cells), 0), n_cells - 1)
    iy = min(max(int((ny + 1.0) * 0.5 * n_cells), 0), n_cells - 1)
    return n_seed[iy * n_cells + ix]


def _no_normal(out_n, out_a, out_r, out_idx, want_idx, r, c):
    """Mark pixel ``(r, c)`` as having no normal: NaN outputs, entry -1."""
    nan = np.nan
    out_n[r, c, 0] = nan
    out_n[r, c, 1] = nan
    out_n[r, c, 2] = nan
    out_a[r, c] = nan
    out_r[r, c] = nan
    if want_idx:
        out_idx[r, c] = -1


def _inv_front2(m, lpos, s_centre, s_radius, like):
    """Inverse squared distances from the calibration sphere's front point to the lights.

    In the dtype of the array ``like`` (the working precision).
    """
    out = np.empty(m, dtype=like.dtype)
    for j in range(m):
        ox = lpos[j, 0] - s_centre[0]
        oy = lpos[j, 1] - s_centre[1]
        oz = lpos[j, 2] - s_centre[2] - s_radius
        out[j] = 1.0 / (ox * ox + oy * oy + oz * oz)
    return out


def _read_pixel(m, row, c, dark, dst, i):
    """Copy column ``c`` of ``row`` (m, n) into ``dst[:, i]``: (all finite, lit count)."""
    z = np.float32(0.0)
    n_lit = 0
    for j in range(m):
        dst[j, i] = row[j, c]  # in the working precision
        x = dst[j, i]
        z += x - x  # NaN when x is NaN or infinite
        n_lit += x > dark
    return z == 0.0, n_lit


def _light_geometry(m, lpos, c, r, zd, focal, ppx, ppy, src, si, lhb, obs_r2):
    """Near lights at pixel ``(r, c)`` seen at depth ``zd``.

    Writes the unit directions from the pixel's 3-D point to the lights into
    ``lhb[:, si]`` and the observation ``src[:, si]`` times the squared distances to them
    into ``obs_r2[:, si]``.
    """
    px = (c - ppx) / focal * zd
    py = -(r - ppy) / focal * zd
    pz = -zd
    for j in range(m):
        lx = lpos[j, 0] - px
        ly = lpos[j, 1] - py
        lz = lpos[j, 2] - pz
        r2 = lx * lx + ly * ly + lz * lz
        il = np.float32(1.0) / np.sqrt(r2)
        lhb[3 * j, si] = lx * il
        lhb[3 * j + 1, si] = ly * il
        lhb[3 * j + 2, si] = lz * il
        obs_r2[j, si] = src[j, si] * r2


def _unit_signature_cell(m, sb, i, v, chart, ox0, oy0, inv_f_cell, f_gx, f_gy):
    """Normalise ``sb[:, i]`` in place (zero where not ``v``): (its norm, its fine chart cell).

    Branch-free, so that the loop of stage (c) around it vectorises. Truncation is the
    floor once clamped to >= 0; a reciprocal instead of two divisions (they were a tenth
    of the far-light kernel's time).
    """
    zero = np.float32(0.0)
    a = zero
    for j in range(m):
        a += sb[j, i] * sb[j, i]
    nrm = np.sqrt(a)
    inv = np.float32(1.0) / nrm if nrm > zero else zero
    u = zero
    vv = zero
    for j in range(m):
        x = sb[j, i] * inv if v else zero
        sb[j, i] = x
        u += chart[0, j] * x
        vv += chart[1, j] * x
    ix = min(max(int((u - ox0) * inv_f_cell), 0), f_gx - 1)
    iy = min(max(int((vv - oy0) * inv_f_cell), 0), f_gy - 1)
    return nrm, iy * f_gx + ix


def _like(x, arr):
    """``x`` in the dtype of the array ``arr``."""
    out = np.empty(1, dtype=arr.dtype)
    out[0] = x
    return out[0]


def _working_scalars(origin, f_cell, max_step, rec):
    """The chart's origin, the inverse fine cell and the step bound in ``rec``'s dtype."""
    return (
        _like(origin[0], rec),
        _like(origin[1], rec),
        _like(1.0 / f_cell, rec),
        _like(max_step, rec),
    )


def _next_run(flags, start, stop):
    """``(i0, i1)``: the first run of true ``flags`` in ``[start, stop)`` (empty at ``stop``)."""
    i0 = start
    while i0 < stop and not flags[i0]:
        i0 += 1
    i1 = i0
    while i1 < stop and flags[i1]:
        i1 += 1
    return i0, i1


def _affine_step(m, sb, i, k, rec, max_step):
    """The affine Gauss-Newton step of entry ``k`` for the signature ``sb[:, i]``.

    Returns the step ``(d0, d1)`` in the entry's tangent coordinates (at most
    ``max_step`` long) and the unit normal it reaches.
    """
    R_P, R_N, R_E, _, _ = _offsets(m)
    d0 = np.float32(0.0)
    d1 = np.float32(0.0)
    for j in range(m):
        dj = sb[j, i] - rec[k, j]
        d0 += rec[k, R_P + j] * dj
        d1 += rec[k, R_P + m + j] * dj
    step = np.sqrt(d0 * d0 + d1 * d1)
    # a select, not a branch: whether a step is clipped is unpredictable (a
    # mispredicted branch here cost a quarter of the far-light kernel's time)
    sc = max_step / step if step > max_step else np.float32(1.0)
    d0 *= sc
    d1 *= sc
    nx = rec[k, R_N] + d0 * rec[k, R_E] + d1 * rec[k, R_E + 3]
    ny = rec[k, R_N + 1] + d0 * rec[k, R_E + 1] + d1 * rec[k, R_E + 4]
    nz = rec[k, R_N + 2] + d0 * rec[k, R_E + 2] + d1 * rec[k, R_E + 5]
    ln = np.float32(1.0) / np.sqrt(nx * nx + ny * ny + nz * nz)
    return d0, d1, nx * ln, ny * ln, nz * ln


def _residual_and_lnorm(m, sb, i, k, rec, d0, d1):
    """``||s - t_k - J_k d||`` and ``||L||`` at the step ``d`` (the entry's if <= 0)."""
    _, _, _, R_J, R_L = _offsets(m)
    res = np.float32(0.0)
    for j in range(m):
        dj = sb[j, i] - rec[k, j] - rec[k, R_J + j] * d0 - rec[k, R_J + m + j] * d1
        res += dj * dj
    lnorm = rec[k, R_L] + rec[k, R_L + 1] * d0 + rec[k, R_L + 2] * d1
    lnorm = lnorm if lnorm > 0 else rec[k, R_L]
    return np.sqrt(res), lnorm


def _near_correct(m, sb, i, k, near_rec, obs_r2, lhb, rot, nrmb):
    """Bring the pixel's observation back to the sphere's light geometry at entry k.

    ``near_rec[k]`` holds, per light, ``u = o x (n x grad L)`` with ``o`` the unit
    direction from the entry's point on the sphere toward the light (3), the inverse
    of their squared distance (1) and ``L(n)`` (1); ``obs_r2[:, i]`` is the observation
    times the squared distances from the pixel's point to the lights and ``lhb[:, i]``
    the unit directions from that point to them. The rotation term of light ``j`` is
    ``omega . (n x grad L) = (l x o) . (n x grad L) = l . u`` (a triple product: three
    products instead of a cross product and a dot; ``|omega| = sin`` of the angle
    instead of the angle, which is a few degrees: a relative error under 0.5 %). Writes
    the unit corrected signature into ``sb[:, i]`` and its norm into ``nrmb[i]``
    (``rot`` is scratch, (m, CHUNK)).
    """
    zero = np.float32(0.0)
    an = zero
    sn2 = zero
    for j in range(m):
        b = 5 * j
        t = (
            lhb[3 * j, i] * near_rec[k, b]
            + lhb[3 * j + 1, i] * near_rec[k, b + 1]
            + lhb[3 * j + 2, i] * near_rec[k, b + 2]
        )
        rot[j, i] = t
        a = near_rec[k, b + 4] + t
        an += a * a
        x = obs_r2[j, i] * near_rec[k, b + 3]
        sb[j, i] = x
        sn2 += x * x
    rho = np.sqrt(sn2 / an) if an > zero else zero
    nrm = zero
    for j in range(m):
        x = sb[j, i] - rho * rot[j, i]
        sb[j, i] = x
        nrm += x * x
    nrm = np.sqrt(nrm)
    inv = np.float32(1.0) / nrm if nrm > zero else zero
    for j in range(m):
        sb[j, i] *= inv
    nrmb[i] = nrm


def _pixel_kernel(
    lights,
    frames,
    region,
    dark,
    min_lit,
    table,
    near_rec,
    max_step,
    n_steps,
    exact,
    max_ring,
    near,
    geometry,
    depth,
    near_region,
    near_cols,
    near_iter,
    out_n,
    out_a,
    out_r,
    out_valid,
    out_nlit,
    out_idx,
    want_idx,
):
    """The pixel kernel; ``lights`` is a tuple of ``m`` zeros, the frames ``(m, H, W)``.

    ``table`` holds the table's look-up arrays and ``geometry`` the near lights'
    positions, the calibration sphere's centre and radius, the focal length and the
    principal point (both built by ``SignatureTable._kernel_arguments``, in the order
    unpacked below). See the module's docstring and
    :meth:`reconstruct.SignatureTable.run_kernel` for the other arguments. Writes ``out_n`` (H, W, 3), ``out_a``, ``out_r``, ``out_valid``,
    ``out_nlit`` (H, W) and, if ``want_idx``, ``out_idx`` (H, W; sorted entries or -1).
    """
    chart, origin, cell, gy, gx, starts, sig, nbr = table[:8]
    f_cell, f_gy, f_gx, f_seed, f_ambiguous, n_cells, n_seed, rec, wchart = table[8:]
    lpos, s_centre, s_radius, focal, ppx, ppy = geometry
    # the length of a tuple is part of its numba type: m is a compile-time constant of
    # each specialisation, so every loop over the lights has a constant trip count
    m = len(lights)
    wt = rec.dtype  # the working precision (see the module's docstring)
    R_N = _offsets(m)[1]
    h = frames.shape[1]
    w = frames.shape[2]
    # stage buffers, one column per pixel of the run
    sb = np.empty((m, CHUNK), dtype=wt)  # the observation, then its unit signature
    ok = np.empty(CHUNK, dtype=np.bool_)
    cellb = np.empty(CHUNK, dtype=np.uint32)  # 32 bits: (c) in 8-pixel vectors; unsigned: (d)
    # unsigned: an unsigned index needs no wraparound, so reading an entry's record
    # costs no sign test and select
    kb = np.empty(CHUNK, dtype=np.uint32)
    nrmb = np.empty(CHUNK, dtype=wt)
    nb = CHUNK if near else 1
    obs_r2 = np.empty((m, nb), dtype=wt)  # near: observation x squared distance to the light
    lhb = np.empty((3 * m, nb), dtype=wt)  # near: unit directions pixel point -> lights
    q = np.empty(m)  # the signature given to the exact search (float64, as the table's)
    rot = np.empty((m, nb), dtype=wt)  # scratch of the near-light correction
    # falloff of the first near pass: relative to the sphere's front point
    inv_front2 = _inv_front2(m, lpos, s_centre, s_radius, rec)
    const_depth = depth.shape[0] == 1 and depth.shape[1] == 1
    # with a constant depth, each column's x coordinate at that depth (stage (b))
    colx = np.empty(w if near and const_depth else 1, dtype=wt)
    if near and const_depth:
        for c in range(w):
            colx[c] = (c - ppx) / focal * depth[0, 0]
    wscalars = np.empty(4, dtype=wt)  # scalars of stage (b) in the working precision
    tmpb = np.empty(CHUNK, dtype=wt)  # scratch row of stage (b)
    finb = np.empty(CHUNK, dtype=wt)  # stage (a): 0 where every frame is finite
    litb = np.empty(CHUNK, dtype=out_nlit.dtype)  # stage (a): lit frames
    # a (1, 1) near region is everywhere: the near-light correction applies to every pixel
    near_all = near_region.shape[0] == 1 and near_region.shape[1] == 1
    nearb = np.empty(CHUNK, dtype=np.bool_)  # the run's pixels that get the correction
    # the default: one step, from the start entry (with near lights: one correction
    # round at the start entry, then that step)
    lean = n_steps == 1 and (not near or near_iter == 1)
    ox0, oy0, inv_f_cell, max_step = _working_scalars(origin, f_cell, max_step, rec)
    nan = np.nan
    for r in range(h):
        for c0 in range(0, w, CHUNK):
            nc = min(CHUNK, w - c0)
            # (a) values, lit count, validity
            # light by light over row views indexed from 0 (contiguous vector loads
            # for C-ordered frames; an index not known to be >= 0 gets numba's
            # wraparound, and a 2-D view of the lights strides: gathers), at most four
            # arrays per loop (see stage (b))
            for i in range(nc):
                finb[i] = 0.0
                litb[i] = 0
            for j in range(m):
                f_row = frames[j, r, c0 : c0 + nc]
                s_row = sb[j]
                for i in range(nc):
                    s_row[i] = f_row[i]  # in the working precision
                    x = s_row[i]
                    finb[i] += x - x  # NaN when x is NaN or infinite
                    litb[i] += x > dark
            region_run = region[r, c0 : c0 + nc]
            nlit_run = out_nlit[r, c0 : c0 + nc]
            for i in range(nc):
                nlit_run[i] = litb[i]
                ok[i] = region_run[i] & (finb[i] == 0.0) & (litb[i] >= min_lit)
            valid_run = out_valid[r, c0 : c0 + nc]
            n_ok = 0
            for i in range(nc):
                valid_run[i] = ok[i]
                n_ok += ok[i]
            if n_ok == 0:
                # nothing to look up in this run (outside a mask, dark background)
                for i in range(nc):
                    _no_normal(out_n, out_a, out_r, out_idx, want_idx, r, c0 + i)
                continue
            # (b) near lights: falloff relative to the sphere's front point and the
            # directions to the lights, over each sub-run of valid near pixels
            # only within the row's span of the near region (``near_cols``): a pass over
            # every pixel's flag cost 0.3 ms per frame
            n_near = 0
            n_lo = 0
            n_hi = 0
            if near:
                n_lo = min(max(near_cols[0 if near_all else r, 0] - c0, 0), nc)
                n_hi = min(max(near_cols[0 if near_all else r, 1] - c0, n_lo), nc)
            if near and near_all:
                for i in range(n_lo, n_hi):
                    nearb[i] = ok[i]
                    n_near += ok[i]
            elif near:
                for i in range(n_lo, n_hi):
                    v = ok[i] & near_region[r, c0 + i]  # bitwise: no branch per pixel
                    nearb[i] = v
                    n_near += v
            i1 = n_lo
            while n_near > 0 and i1 < n_hi:
                i0, i1 = _next_run(nearb, i1, n_hi)
                if const_depth:
                    # light by light over the sub-run, on contiguous rows of the stage
                    # buffers (five times faster than pixel by pixel over 2-D indices)
                    zd = depth[0, 0]
                    py = -(r - ppy) / focal * zd
                    pz = -zd
                    for j in range(m):
                        wscalars[0] = lpos[j, 0]
                        wscalars[1] = lpos[j, 1] - py
                        wscalars[2] = lpos[j, 2] - pz
                        lx0 = wscalars[0]
                        ly = wscalars[1]
                        lz = wscalars[2]
                        lyz = ly * ly + lz * lz
                        f2 = inv_front2[j]
                        # views of the sub-run, indexed from 0 (an index not known to
                        # be >= 0 gets numba's wraparound, which stops the vectoriser),
                        # in three loops of at most four arrays (with more, it gives up
                        # on proving that they do not overlap)
                        n_run = i1 - i0
                        hx = lhb[3 * j, i0:i1]
                        hy = lhb[3 * j + 1, i0:i1]
                        hz = lhb[3 * j + 2, i0:i1]
                        orow = obs_r2[j, i0:i1]
                        srow = sb[j, i0:i1]
                        cx = colx[c0 + i0 : c0 + i1]
                        for t in range(n_run):
                            lx = lx0 - cx[t]
                            r2 = lx * lx + lyz
                            tmpb[t] = r2
                            x = srow[t] * r2
                            orow[t] = x
                            srow[t] = x * f2
                        for t in range(n_run):
                            il = np.float32(1.0) / np.sqrt(tmpb[t])
                            hx[t] = (lx0 - cx[t]) * il
                            tmpb[t] = il
                        for t in range(n_run):
                            hy[t] = ly * tmpb[t]
                            hz[t] = lz * tmpb[t]
                    continue
                for i in range(i0, i1):
                    c = c0 + i
                    zd = depth[r, c]
                    _light_geometry(m, lpos, c, r, zd, focal, ppx, ppy, sb, i, lhb, obs_r2)
                    for j in range(m):
                        sb[j, i] = obs_r2[j, i] * inv_front2[j]
            # (c) unit signature and fine chart cell (branch-free: vectorised);
            # invalid pixels get a zero signature so that their cell is defined
            for i in range(nc):
                nrmb[i], cellb[i] = _unit_signature_cell(
                    m, sb, i, ok[i], wchart, ox0, oy0, inv_f_cell, f_gx, f_gy
                )
            # (d) start entry: the cell's seed (a gather, vectorised), or the exact
            # search
            for i in range(nc):
                kb[i] = f_seed[cellb[i]]
            for i in range(nc):
                if ok[i] and (exact or f_ambiguous[cellb[i]]):
                    for j in range(m):
                        q[j] = sb[j, i]
                    kb[i] = _nearest_exact(
                        m, q, kb[i], chart, origin, cell, gy, gx, starts, sig, nbr, max_ring
                    )
            # (e0) near lights: the first correction round, at the start entry, over
            # each sub-run of valid near pixels (branch-free: vectorised). The start
            # entry is as good a linearisation point as the entry nearest a first
            # far-light step (same errors on the bench's walkers) and saves that step
            # and the normal's entry search.
            i1 = n_lo
            while n_near > 0 and i1 < n_hi:
                i0, i1 = _next_run(nearb, i1, n_hi)
                # views of the sub-run indexed from 0 (no wraparound, see stage (b))
                sb_run = sb[:, i0:i1]
                kb_run = kb[i0:i1]
                obs_run = obs_r2[:, i0:i1]
                lhb_run = lhb[:, i0:i1]
                rot_run = rot[:, i0:i1]
                nrm_run = nrmb[i0:i1]
                for t in range(i1 - i0):
                    _near_correct(
                        m, sb_run, t, kb_run[t], near_rec, obs_run, lhb_run, rot_run, nrm_run
                    )
            # (e) refinement and outputs
            if lean and 8 * n_ok >= 7 * nc:
                # (nearly) all valid: branch-free over the run, NaN selected at the
                # end (invalid pixels have a zero signature and a defined entry)
                # outputs through views of the run indexed from 0 (no wraparound)
                n_run = out_n[r, c0 : c0 + nc]
                r_run = out_r[r, c0 : c0 + nc]
                a_run = out_a[r, c0 : c0 + nc]
                for i in range(nc):
                    k = kb[i]
                    d0, d1, nx, ny, nz = _affine_step(m, sb, i, k, rec, max_step)
                    res, lnorm = _residual_and_lnorm(m, sb, i, k, rec, d0, d1)
                    v = ok[i]
                    n_run[i, 0] = nx if v else nan
                    n_run[i, 1] = ny if v else nan
                    n_run[i, 2] = nz if v else nan
                    r_run[i] = res if v else nan
                    a_run[i] = nrmb[i] / lnorm if v else nan
                if want_idx:
                    for i in range(nc):
                        out_idx[r, c0 + i] = kb[i] if ok[i] else -1
                continue
            for i in range(nc):
                c = c0 + i
                if not ok[i]:
                    _no_normal(out_n, out_a, out_r, out_idx, want_idx, r, c)
                    continue
                k = kb[i]
                nrm = nrmb[i]
                d0 = np.float32(0.0)
                d1 = np.float32(0.0)
                nx = rec[k, R_N]
                ny = rec[k, R_N + 1]
                nz = rec[k, R_N + 2]
                if near and n_lo <= i < n_hi and nearb[i]:
                    # correction rounds: the first (at the start entry) was (e0), each
                    # later one at the entry of the current normal
                    for step_i in range(near_iter):
                        if step_i > 0:
                            k = _entry_of_normal(nx, ny, n_cells, n_seed)
                            _near_correct(m, sb, i, k, near_rec, obs_r2, lhb, rot, nrmb)
                        d0, d1, nx, ny, nz = _affine_step(m, sb, i, k, rec, max_step)
                    nrm = nrmb[i]
                else:
                    for step_i in range(n_steps):
                        if step_i > 0:
                            k2 = _entry_of_normal(nx, ny, n_cells, n_seed)
                            if k2 == k:
                                continue
                            k = k2
                        d0, d1, nx, ny, nz = _affine_step(m, sb, i, k, rec, max_step)
                res, lnorm = _residual_and_lnorm(m, sb, i, k, rec, d0, d1)
                if want_idx:
                    out_idx[r, c] = k
                out_n[r, c, 0] = nx
                out_n[r, c, 1] = ny
                out_n[r, c, 2] = nz
                out_r[r, c] = res
                out_a[r, c] = nrm / lnorm


def _scan_kernel(
    lights,
    frames,
    region,
    dark,
    min_lit,
    table,
    near_rec,
    max_step,
    geometry,
    depths,
    rounds,
    out_median,
):
    """Median near-light look-up residual of ``region`` at each constant depth of ``depths``.

    ``out_median[t]`` (inf where no pixel has a residual) for ``depths[t]``; the other
    arguments are the pixel kernel's. At every
    depth each pixel gets the pixel kernel's near-light look-up with ``rounds``
    correction rounds (the first at the chart's start entry for the falloff-corrected
    signature, each later one at the entry of the normal found) and the residual
    of the last round's affine step; but the pixels are read once for all the depths,
    and there is one call for the scan instead of one look-up (checks, allocations,
    whole-frame outputs) per depth. (Continuing each depth from the previous one's
    normal with a single round, which would halve the work, flattens the residual
    curve away from its minimum: a wrong depth shows only after a second round.)
    """
    chart, origin, cell, gy, gx, starts, sig, nbr = table[:8]
    f_cell, f_gy, f_gx, f_seed, f_ambiguous, n_cells, n_seed, rec, wchart = table[8:]
    lpos, s_centre, s_radius, focal, ppx, ppy = geometry
    m = len(lights)
    h = frames.shape[1]
    w = frames.shape[2]
    n_d = depths.shape[0]
    wt = rec.dtype
    sb = np.empty((m, 1), dtype=wt)
    obs = np.empty((m, 1), dtype=wt)
    obs_r2 = np.empty((m, 1), dtype=wt)
    lhb = np.empty((3 * m, 1), dtype=wt)
    rot = np.empty((m, 1), dtype=wt)
    nrmb = np.empty(1, dtype=wt)
    q = np.empty(m)
    inv_front2 = _inv_front2(m, lpos, s_centre, s_radius, rec)
    ox0, oy0, inv_f_cell, max_step = _working_scalars(origin, f_cell, max_step, rec)
    resid = np.empty((n_d, h * w))
    n_px = 0
    for r in range(h):
        row = frames[:, r, :]
        for c in range(w):
            if not region[r, c]:
                continue
            finite, n_lit = _read_pixel(m, row, c, dark, obs, 0)
            if not (finite and n_lit >= min_lit):
                continue
            for t in range(n_d):
                _light_geometry(m, lpos, c, r, depths[t], focal, ppx, ppy, obs, 0, lhb, obs_r2)
                # the start entry as the pixel kernel's: falloff relative to the sphere's
                # front point, chart cell, exact search if the cell is ambiguous
                for j in range(m):
                    sb[j, 0] = obs_r2[j, 0] * inv_front2[j]
                _, cl = _unit_signature_cell(
                    m, sb, 0, True, wchart, ox0, oy0, inv_f_cell, f_gx, f_gy
                )
                k = f_seed[cl]
                if f_ambiguous[cl]:
                    for j in range(m):
                        q[j] = sb[j, 0]
                    k = _nearest_exact(m, q, k, chart, origin, cell, gy, gx, starts, sig, nbr, -1)
                res = np.inf
                nx = ny = nz = 0.0
                for round_i in range(rounds):
                    if round_i > 0:
                        k = _entry_of_normal(nx, ny, n_cells, n_seed)
                    _near_correct(m, sb, 0, k, near_rec, obs_r2, lhb, rot, nrmb)
                    d0, d1, nx, ny, nz = _affine_step(m, sb, 0, k, rec, max_step)
                    if round_i == rounds - 1:
                        res, _ = _residual_and_lnorm(m, sb, 0, k, rec, d0, d1)
                resid[t, n_px] = res
            n_px += 1
    vals = np.empty(n_px)  # the finite residuals of one depth
    for t in range(n_d):
        n = 0
        for p in range(n_px):
            x = resid[t, p]
            if x - x == 0.0:
                vals[n] = x
                n += 1
        out_median[t] = np.median(vals[:n]) if n > 0 else np.inf


def _top_peaks(frames, heap):
    """The largest per-pixel maxima over the frames (NaN ignored, finite ones only).

    Keeps the ``heap.shape[0]`` largest finite maxima in ``heap`` (of the frames'
    dtype; a min-heap, in heap order) and returns how many pixels have a finite
    maximum; ``heap`` then holds ``min(that, heap.shape[0])`` values.
    """
    m, h, w = frames.shape
    cap = heap.shape[0]
    n = 0
    row = np.empty(w, dtype=heap.dtype)  # the frames' dtype
    for r in range(h):
        # the row's maxima first (a branch-free loop: vectorised), then the heap
        for c in range(w):
            row[c] = -np.inf
        for j in range(m):
            for c in range(w):
                x = frames[j, r, c]
                row[c] = x if x > row[c] else row[c]  # NaN never wins: ignored
        for c in range(w):
            p = row[c]
            if not p - p == 0.0:
                continue  # no finite maximum
            if n < cap:
                # push: sift up
                i = n
                while i > 0:
                    up = (i - 1) // 2
                    if heap[up] <= p:
                        break
                    heap[i] = heap[up]
                    i = up
                heap[i] = p
            elif p > heap[0]:
                # replace the smallest kept: sift down
                i = 0
                while True:
                    a = 2 * i + 1
                    if a >= cap:
                        break
                    b = a + 1
                    if b < cap and heap[b] < heap[a]:
                        a = b
                    if heap[a] >= p:
                        break
                    heap[i] = heap[a]
                    i = a
                heap[i] = p
            n += 1
    return n


# compiled inline into their callers (numba IR), so no cache entry of their own.
# Contraction: fused multiply-adds (see the module's docstring)
_INLINED = (
    _offsets,
    _dot_sig,
    _nearest_exact,
    _entry_of_normal,
    _no_normal,
    _inv_front2,
    _read_pixel,
    _light_geometry,
    _unit_signature_cell,
    _like,
    _working_scalars,
    _next_run,
    _affine_step,
    _residual_and_lnorm,
    _near_correct,
)
