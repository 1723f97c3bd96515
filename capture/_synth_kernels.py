"""Compiled kernels of the synthetic booth's renderer (numba).

The renderer's frames are reference data for many benchmarks, so these kernels compute
what the earlier numpy/OpenCV code computed, operation for operation, in one pass over
the pixels instead of many passes over full-frame temporaries:

- bilinear samples reproduce ``cv2.remap`` (``INTER_LINEAR``, float32 image and maps):
  coordinates rounded to 1/32 pixel, the four weights of that grid and the sum
  ``((p11 w3 + p10 w2) + p01 w1) + p00 w0`` in fused multiply-adds, as OpenCV's vector
  path evaluates it (its scalar path, for a few pixels per row, differs in the last bit);
- :func:`head_rays` and :func:`rotate` do (N, 3) @ (3, 3) products in OpenBLAS's order
  (the same bits as numpy's matmul, without BLAS threads);
- :func:`march` walks each ray over the face's height field in the same 36 steps and
  10 bisections as the vectorised version did, but stops at the first crossing and
  skips samples where the ray is clearly above every cell it would read (the march only
  uses the sign of the gap between ray and surface);
- :func:`warp_scene` (motion), :func:`shade` (BRDF and light falloff, in numpy's order
  of operations), :func:`sensor_codes` (noise and quantisation), :func:`height_normals`
  and :func:`shadow_step` replace numpy expressions element for element.

Importing this module imports numba but compiles nothing: each kernel compiles on its
first call and numba caches the machine code on disk. numba is a hard dependency; the
renderer imports this module on first use only because importing numba takes most of a
second, which ``import capture`` (for reading frame sets, say) need not pay.
"""

from __future__ import annotations

import math

import numba
import numba.extending
import numpy as np

_OPTS = {"cache": True, "nogil": True, "error_model": "numpy"}


@numba.extending.intrinsic
def _fma_f32(typingctx, a, b, c):
    # LLVM's fused multiply-add (one instruction where the CPU has FMA).
    sig = numba.types.float32(numba.types.float32, numba.types.float32, numba.types.float32)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@numba.extending.intrinsic
def _fma_f64(typingctx, a, b, c):
    sig = numba.types.float64(numba.types.float64, numba.types.float64, numba.types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@numba.njit(inline="always", **_OPTS)
def _row_times(p0, p1, p2, m, j):
    # Row j of m times (p0, p1, p2) in OpenBLAS's order (what numpy's matmul gave):
    # the first product, then two fused multiply-adds.
    return _fma_f64(p2, m[j, 2], _fma_f64(p1, m[j, 1], p0 * m[j, 0]))


@numba.njit(**_OPTS)
def rotate(points, matrix):
    """``points @ matrix.T`` for points (N, 3) and a (3, 3) matrix, without BLAS.

    numpy hands this product to BLAS, whose threads cost more than the product on a
    busy machine; the result is the same to the bit.
    """
    out = np.empty((points.shape[0], 3))
    for i in range(points.shape[0]):
        p0, p1, p2 = points[i, 0], points[i, 1], points[i, 2]
        for j in range(3):
            out[i, j] = _row_times(p0, p1, p2, matrix, j)
    return out


@numba.njit(**_OPTS)
def head_rays(rays, rt, o, w_top, w_bot, u_lo, u_hi, v_lo, v_hi):
    """The rays (N, 3) that pass over a (u, v) box between two heights of the face.

    A ray's local coordinates are ``t * e - o`` with ``e = 1000 R^T d`` (mm); it enters
    the plane ``w = w_top`` at ``t_top`` and leaves ``w = w_bot`` at ``t_bot``.

    Returns the rays' indices, their ``e`` (K, 3), ``t_top`` and ``t_bot`` (K,).
    """
    n = rays.shape[0]
    idx = np.empty(n, dtype=np.int64)
    ee = np.empty((n, 3))
    ta = np.empty(n)
    tb = np.empty(n)
    k = 0
    for i in range(n):
        r0, r1, r2 = rays[i, 0], rays[i, 1], rays[i, 2]
        e0 = _row_times(r0, r1, r2, rt, 0) * 1000.0
        e1 = _row_times(r0, r1, r2, rt, 1) * 1000.0
        e2 = _row_times(r0, r1, r2, rt, 2) * 1000.0
        t_top = (w_top + o[2]) / e2
        t_bot = (w_bot + o[2]) / e2
        u_a, v_a = t_top * e0 - o[0], t_top * e1 - o[1]
        u_b, v_b = t_bot * e0 - o[0], t_bot * e1 - o[1]
        if (
            max(u_a, u_b) > u_lo
            and min(u_a, u_b) < u_hi
            and max(v_a, v_b) > v_lo
            and min(v_a, v_b) < v_hi
        ):
            idx[k] = i
            ee[k, 0], ee[k, 1], ee[k, 2] = e0, e1, e2
            ta[k] = t_top
            tb[k] = t_bot
            k += 1
    return idx[:k].copy(), ee[:k].copy(), ta[:k].copy(), tb[:k].copy()


@numba.njit(inline="always", **_OPTS)
def _fma32(a, b, c):
    return _fma_f32(np.float32(a), np.float32(b), np.float32(c))


@numba.njit(inline="always", **_OPTS)
def _fetch(img, r, c, cval):
    if r >= 0 and r < img.shape[0] and c >= 0 and c < img.shape[1]:
        return img[r, c]
    return cval


@numba.njit(inline="always", **_OPTS)
def _bilinear(img, x, y, cval):
    """``cv2.remap`` of float32 ``img`` at float32 (x, y), INTER_LINEAR, constant border."""
    xi = np.int64(np.rint(x * np.float32(32.0)))
    yi = np.int64(np.rint(y * np.float32(32.0)))
    ix = xi >> 5
    iy = yi >> 5
    h, w = img.shape
    if ix >= w or ix + 1 < 0 or iy >= h or iy + 1 < 0:
        return cval
    ax = np.float32(xi & 31) * np.float32(1.0 / 32.0)
    ay = np.float32(yi & 31) * np.float32(1.0 / 32.0)
    one = np.float32(1.0)
    w0 = (one - ay) * (one - ax)
    w1 = (one - ay) * ax
    w2 = ay * (one - ax)
    w3 = ay * ax
    if ix >= 0 and ix < w - 1 and iy >= 0 and iy < h - 1:
        p00 = img[iy, ix]
        p01 = img[iy, ix + 1]
        p10 = img[iy + 1, ix]
        p11 = img[iy + 1, ix + 1]
    else:
        p00 = _fetch(img, iy, ix, cval)
        p01 = _fetch(img, iy, ix + 1, cval)
        p10 = _fetch(img, iy + 1, ix, cval)
        p11 = _fetch(img, iy + 1, ix + 1, cval)
    acc = p11 * w3
    acc = _fma32(p10, w2, acc)
    acc = _fma32(p01, w1, acc)
    return _fma32(p00, w0, acc)


@numba.njit(**_OPTS)
def sample(img, gx, gy, cval):
    """Bilinear samples (N,) of ``img`` at float64 grid points ``gx, gy`` (N,)."""
    out = np.empty(gx.shape[0], dtype=np.float32)
    cv = np.float32(cval)
    for i in range(gx.shape[0]):
        out[i] = _bilinear(img, np.float32(gx[i]), np.float32(gy[i]), cv)
    return out


@numba.njit(inline="always", **_OPTS)
def _grid_xy(u, v, u0, v0, step, inv_step):
    """Face-grid (column, row) of local (u, v), float32 as ``cv2.remap`` maps.

    ``inv_step`` > 0 only where it is exactly 1 / step (step a power of two), so that
    multiplying by it is dividing by step.
    """
    if inv_step > 0:
        return np.float32((u - u0) * inv_step), np.float32((v0 - v) * inv_step)
    return np.float32((u - u0) / step), np.float32((v0 - v) / step)


@numba.njit(**_OPTS)
def march(ee, ta, tb, o, height, bound, u0, v0, step, ts, n_bisect, cval):
    """First crossing of each ray ``t * ee[i] - o`` into the height field (NaN: none).

    The ray is walked from ``ta`` to ``tb`` at the fractions ``ts``; the first step
    that goes from above the surface to on or below it is bisected ``n_bisect`` times.
    Only the sign of the gap between ray and surface decides, so a step where the ray
    is more than 0.01 mm above ``bound`` (from :func:`height_bound`: the highest cell a
    sample there could read) is above the surface without sampling it; the bilinear sum
    exceeds its largest term by rounding only (< 1e-3 mm for heights within 1000 mm).

    Rays go through the steps in groups of ``B``, the bound test of a group in one
    loop: one ray's steps depend on each other, a group's rays do not.
    """
    B = 64
    n = ee.shape[0]
    out = np.full(n, np.nan)
    mant, _ = math.frexp(step)
    inv_step = 1.0 / step if mant == 0.5 else -1.0
    cv = np.float32(cval)
    o0, o1, o2 = o[0], o[1], o[2]
    bh, bw = bound.shape
    n_steps = ts.shape[0]
    # Per group: start, extent and direction of the rays, and their march state.
    a = np.empty(B)
    d = np.empty(B)
    e0 = np.empty(B)
    e1 = np.empty(B)
    e2 = np.empty(B)
    lo = np.empty(B)
    hi = np.empty(B)
    above = np.empty(B, dtype=np.bool_)
    active = np.empty(B, dtype=np.bool_)
    near = np.empty(B, dtype=np.bool_)
    t_k = np.empty(B)
    w_k = np.empty(B)
    x_k = np.empty(B, dtype=np.float32)
    y_k = np.empty(B, dtype=np.float32)
    for start in range(0, n, B):
        m = min(B, n - start)
        for j in range(B):
            i = min(start + j, n - 1)  # a short last group repeats its last ray
            a[j] = ta[i]
            d[j] = tb[i] - ta[i]
            e0[j] = ee[i, 0]
            e1[j] = ee[i, 1]
            e2[j] = ee[i, 2]
        for j in range(m):
            lo[j] = a[j]
            hi[j] = np.nan
            active[j] = True
            x, y = _grid_xy(a[j] * e0[j] - o0, a[j] * e1[j] - o1, u0, v0, step, inv_step)
            g = a[j] * e2[j] - o2 - np.float64(_bilinear(height, x, y, cv))
            above[j] = g > 0
        n_active = m
        for k in range(1, n_steps):
            if n_active == 0:
                break
            s = ts[k]
            for j in range(B):
                t = a[j] + s * d[j]
                wr = t * e2[j] - o2
                x, y = _grid_xy(t * e0[j] - o0, t * e1[j] - o1, u0, v0, step, inv_step)
                fx = min(max(np.floor(x) + np.float32(3.0), np.float32(0.0)), np.float32(bw - 1))
                fy = min(max(np.floor(y) + np.float32(3.0), np.float32(0.0)), np.float32(bh - 1))
                near[j] = wr - np.float64(bound[np.int32(fy), np.int32(fx)]) <= 0.01
                t_k[j] = t
                w_k[j] = wr
                x_k[j] = x
                y_k[j] = y
            for j in range(m):
                if not active[j]:
                    continue
                if near[j]:
                    g = w_k[j] - np.float64(_bilinear(height, x_k[j], y_k[j], cv))
                    if above[j] and g <= 0:
                        hi[j] = t_k[j]
                        active[j] = False
                        n_active -= 1
                        continue
                    above[j] = g > 0
                else:
                    above[j] = True
                lo[j] = t_k[j]
        for _ in range(n_bisect):
            for j in range(m):
                if np.isnan(hi[j]):
                    continue
                mid = 0.5 * (lo[j] + hi[j])
                x, y = _grid_xy(mid * e0[j] - o0, mid * e1[j] - o1, u0, v0, step, inv_step)
                g = mid * e2[j] - o2 - np.float64(_bilinear(height, x, y, cv))
                if g > 0:
                    lo[j] = mid
                else:
                    hi[j] = mid
        for j in range(m):
            if not np.isnan(hi[j]):
                out[start + j] = 0.5 * (lo[j] + hi[j])
    return out


@numba.njit(inline="always", **_OPTS)
def _clamp(i, n):
    return 0 if i < 0 else (n - 1 if i >= n else i)


@numba.njit(**_OPTS)
def _warp_axis(coords, n):
    """Per destination column (or row): the nearest source pixel (-1: off the image), the
    two bilinear neighbours (border replicated) and the weight of the second, as
    ``cv2.remap`` rounds float32 maps (nearest: half to even; bilinear: 1/32 pixel).
    """
    m = coords.shape[0]
    nearest = np.empty(m, dtype=np.int64)
    first = np.empty(m, dtype=np.int64)
    second = np.empty(m, dtype=np.int64)
    frac = np.empty(m, dtype=np.float32)
    for i in range(m):
        x = coords[i]
        xr = np.int64(np.rint(x))
        nearest[i] = xr if 0 <= xr < n else -1
        xi = np.int64(np.rint(x * np.float32(32.0)))
        first[i] = _clamp(xi >> 5, n)
        second[i] = _clamp((xi >> 5) + 1, n)
        frac[i] = np.float32(xi & 31) * np.float32(1.0 / 32.0)
    return nearest, first, second, frac


@numba.njit(**_OPTS)
def warp_scene(slots, material, wall, xs, ys, point, shift, grid):
    """A scene after a similarity warp: the pixels that land on the object, and theirs.

    Destination pixel (c, r) reads the source at (``xs[c]``, ``ys[r]``) (float32):
    ``slots`` (H, W) at the nearest pixel (rounded half to even, as
    ``cv2.INTER_NEAREST``; -1: the wall) and the (N, 7) ``material`` (the wall's
    ``wall`` (7,) off the object) bilinearly, as ``cv2.remap`` with the border
    replicated. The three last channels are a normal, renormalised. Points (N, 3) and
    grid coordinates (N, 2) are the nearest source pixel's through float32, points
    moved by ``shift`` (3,).

    Returns
    -------
    index, src : (M,) int64
        Destination flat indices and source slots.
    values : (M, 4) float64
        Albedo, specular, roughness, f0.
    normal, point : (M, 3) float64
    grid : (M, 2) float64
    """
    h, w = slots.shape
    col_n, col_a, col_b, col_f = _warp_axis(xs, w)
    row_n, row_a, row_b, row_f = _warp_axis(ys, h)
    n = 0
    for r in range(h):
        if row_n[r] < 0:
            continue
        for c in range(w):
            if col_n[c] >= 0 and slots[row_n[r], col_n[c]] >= 0:
                n += 1
    index = np.empty(n, dtype=np.int64)
    src = np.empty(n, dtype=np.int64)
    values = np.empty((n, 4))
    normal = np.empty((n, 3))
    point_out = np.empty((n, 3))
    grid_out = np.empty((n, 2))
    sample = np.empty(7, dtype=np.float32)
    one = np.float32(1.0)
    j = 0
    for r in range(h):
        if row_n[r] < 0:
            continue
        ay = row_f[r]
        r0 = row_a[r]
        r1 = row_b[r]
        for c in range(w):
            if col_n[c] < 0:
                continue
            s = slots[row_n[r], col_n[c]]
            if s < 0:
                continue
            ax = col_f[c]
            c0 = col_a[c]
            c1 = col_b[c]
            w0 = (one - ay) * (one - ax)
            w1 = (one - ay) * ax
            w2 = ay * (one - ax)
            w3 = ay * ax
            q00 = slots[r0, c0]
            q01 = slots[r0, c1]
            q10 = slots[r1, c0]
            q11 = slots[r1, c1]
            for k in range(7):
                p00 = material[q00, k] if q00 >= 0 else wall[k]
                p01 = material[q01, k] if q01 >= 0 else wall[k]
                p10 = material[q10, k] if q10 >= 0 else wall[k]
                p11 = material[q11, k] if q11 >= 0 else wall[k]
                acc = p11 * w3
                acc = _fma32(p10, w2, acc)
                acc = _fma32(p01, w1, acc)
                sample[k] = _fma32(p00, w0, acc)
            index[j] = r * w + c
            src[j] = s
            for k in range(4):
                values[j, k] = np.float64(sample[k])
            nx = np.float64(sample[4])
            ny = np.float64(sample[5])
            nz = np.float64(sample[6])
            norm = max(np.sqrt((nx * nx + ny * ny) + nz * nz), 1e-12)
            normal[j, 0] = nx / norm
            normal[j, 1] = ny / norm
            normal[j, 2] = nz / norm
            for k in range(3):
                point_out[j, k] = np.float64(np.float32(point[s, k])) + shift[k]
            for k in range(2):
                grid_out[j, k] = np.float64(np.float32(grid[s, k]))
            j += 1
    return index, src, values, normal, point_out, grid_out


@numba.njit(inline="always", **_OPTS)
def _dot3(a0, a1, a2, b0, b1, b2):
    # The order in which np.einsum("...i,...i->...") sums three products.
    return (a0 * b0 + a2 * b2) + a1 * b1


@numba.njit(**_OPTS)
def shade(point, normal, albedo, specular, roughness, f0, light, intensity):
    """Radiance (N,) of a point light at ``light`` (3,) of ``intensity``.

    The diffuse + Cook-Torrance BRDF of :func:`capture._synth_render.brdf_radiance`
    times the inverse-square irradiance, fused per pixel.
    """
    n = point.shape[0]
    out = np.empty(n)
    for i in range(n):
        px, py, pz = point[i, 0], point[i, 1], point[i, 2]
        lx, ly, lz = light[0] - px, light[1] - py, light[2] - pz
        r2 = (lx * lx + ly * ly) + lz * lz
        rl = np.sqrt(r2)
        lx, ly, lz = lx / rl, ly / rl, lz / rl
        pn = np.sqrt((px * px + py * py) + pz * pz)
        vx, vy, vz = -px / pn, -py / pn, -pz / pn
        nx, ny, nz = normal[i, 0], normal[i, 1], normal[i, 2]
        nl = _dot3(nx, ny, nz, lx, ly, lz)
        nv = max(_dot3(nx, ny, nz, vx, vy, vz), 1e-3)
        hx, hy, hz = lx + vx, ly + vy, lz + vz
        hn = max(np.sqrt((hx * hx + hy * hy) + hz * hz), 1e-12)
        hx, hy, hz = hx / hn, hy / hn, hz / hn
        nh = min(max(_dot3(nx, ny, nz, hx, hy, hz), 1e-6), 1.0)
        vh = min(max(_dot3(vx, vy, vz, hx, hy, hz), 1e-6), 1.0)
        m2 = roughness[i] * roughness[i]
        nh2 = nh * nh
        beckmann = np.exp((nh2 - 1.0) / (m2 * nh2)) / (np.pi * m2 * nh2 * nh2)
        geom = min(1.0, min(2 * nh * nv / vh, 2 * nh * max(nl, 0.0) / vh))
        fresnel = f0[i] + (1.0 - f0[i]) * math.pow(1.0 - vh, 5.0)
        spec = specular[i] * (fresnel / f0[i]) * beckmann * geom / (4.0 * nv)
        rad = albedo[i] * nl + spec if nl > 0 else 0.0
        out[i] = intensity / r2 * rad
    return out


@numba.njit(**_OPTS)
def sensor_codes(signal, noise, full_well, read_var, top):
    """Shot and read noise, clipping and quantisation (see ``_synth_render.sensor``)."""
    flat = signal.reshape(-1)
    z = noise.reshape(-1)
    out = np.empty(flat.shape[0], dtype=np.float32)
    for i in range(flat.shape[0]):
        s = max(flat[i], 0.0)
        noisy = s + z[i] * np.sqrt(s / full_well + read_var)
        noisy = min(max(noisy, 0.0), 1.0)
        out[i] = np.float32(np.rint(noisy * top) / top)
    return out.reshape(signal.shape)


@numba.njit(**_OPTS)
def height_normals(height, floor, step):
    """Unit normals (Gv, Gu, 3) of a height field by central differences (float32).

    Cells at or below ``floor`` have no surface; a normal that needs one is (0, 0, 0),
    as are the gradient's edge terms (zero differences at the grid's border). The same
    operations as ``np.linalg.norm`` and ``np.nan_to_num`` on the stacked gradient.
    """
    gv, gu = height.shape
    out = np.zeros((gv, gu, 3), dtype=np.float32)
    two_step = 2 * step
    for r in range(gv):
        for c in range(gu):
            du = 0.0
            dv = 0.0
            if 0 < c < gu - 1:
                a = height[r, c + 1]
                b = height[r, c - 1]
                if a > floor and b > floor:
                    du = (np.float64(a) - np.float64(b)) / two_step
                else:
                    continue
            if 0 < r < gv - 1:
                a = height[r + 1, c]
                b = height[r - 1, c]
                if a > floor and b > floor:
                    dv = -(np.float64(a) - np.float64(b)) / two_step  # rows go down in v
                else:
                    continue
            nx = -du
            ny = -dv
            norm = np.sqrt((nx * nx + ny * ny) + 1.0)
            out[r, c, 0] = nx / norm
            out[r, c, 1] = ny / norm
            out[r, c, 2] = 1.0 / norm
    return out


@numba.njit(**_OPTS)
def shadow_step(blocked, sampled, height, rise):
    """``blocked |= sampled > height + rise + 0.2`` (all (Gv, Gu); the sum in float64)."""
    gv, gu = height.shape
    for r in range(gv):
        for c in range(gu):
            if sampled[r, c] > np.float64(height[r, c]) + rise + 0.2:
                blocked[r, c] = True


def height_bound(height, cval):
    """Bound (Gv + 5, Gu + 5) on the cells that a bilinear sample reads.

    A sample at a point whose ``floor`` coordinates are (fx, fy) reads cells in rows
    fy..fy + 2 and columns fx..fx + 2 (its 1/32-pixel rounding may move it to the next
    cell); entry ``[fy + 3, fx + 3]`` is their highest height, cells off the grid
    counting as ``cval``. The outermost entries are ``cval``: indices clamped into the
    table stay correct bounds off the grid.
    """
    pad = np.pad(height, ((3, 4), (3, 4)), constant_values=cval)
    cols = np.maximum(np.maximum(pad[:, :-2], pad[:, 1:-1]), pad[:, 2:])
    return np.maximum(np.maximum(cols[:-2], cols[1:-1]), cols[2:])
