"""Compiled kernels of the synthetic booth's renderer (numba, compiled on first use).

The renderer's frames are reference data for many benchmarks, so these kernels compute
what the earlier numpy/OpenCV code computed, operation for operation:

- bilinear samples are OpenCV's ``cv2.remap`` (``INTER_LINEAR``, float32 image and maps,
  constant border) reproduced: coordinates rounded to 1/32 pixel, the four weights of
  that grid, and the sum ``((p11 w3 + p10 w2) + p01 w1) + p00 w0`` with fused
  multiply-adds, as OpenCV's build evaluates it;
- the ray march over the face's height field walks the same 36 steps and 10 bisection
  steps per ray as the vectorised version, but stops a ray at its first crossing (the
  vectorised code computed, and discarded, the remaining steps), and skips the sample
  where the ray is clearly above every cell it would read: the march only ever uses the
  sign of the gap between ray and surface.

Nothing is compiled at import: :func:`get_kernels` builds them on the first call and
numba caches the machine code on disk.
"""

from __future__ import annotations

_KERNELS = None


def get_kernels():
    """The compiled kernels as a namespace (``sample``, ``march``, ``shadow``)."""
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = _build()
    return _KERNELS


def _build():
    import math
    from types import SimpleNamespace

    import numba
    import numpy as np

    opts = {"cache": True, "nogil": True, "error_model": "numpy"}

    @numba.njit(inline="always", **opts)
    def fma32(a, b, c):
        # a * b is exact in float64 (two 24-bit mantissas); one rounding to float32 after
        # the sum gives the fused multiply-add except in ties of the double rounding
        # (probability ~2**-29 per operation).
        return np.float32(np.float64(a) * np.float64(b) + np.float64(c))

    @numba.njit(inline="always", **opts)
    def fetch(img, r, c, cval):
        if r >= 0 and r < img.shape[0] and c >= 0 and c < img.shape[1]:
            return img[r, c]
        return cval

    @numba.njit(inline="always", **opts)
    def bilinear(img, x, y, cval):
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
            p00 = fetch(img, iy, ix, cval)
            p01 = fetch(img, iy, ix + 1, cval)
            p10 = fetch(img, iy + 1, ix, cval)
            p11 = fetch(img, iy + 1, ix + 1, cval)
        acc = p11 * w3
        acc = fma32(p10, w2, acc)
        acc = fma32(p01, w1, acc)
        return fma32(p00, w0, acc)

    @numba.njit(**opts)
    def sample(img, gx, gy, cval):
        """Bilinear samples (N,) of ``img`` at float64 grid points ``gx, gy`` (N,)."""
        out = np.empty(gx.shape[0], dtype=np.float32)
        cv = np.float32(cval)
        for i in range(gx.shape[0]):
            out[i] = bilinear(img, np.float32(gx[i]), np.float32(gy[i]), cv)
        return out

    @numba.njit(inline="always", **opts)
    def gap(t, e0, e1, e2, o0, o1, o2, height, bound, u0, v0, step, inv_step, cval):
        """Ray height minus surface height at ray parameter t (> 0: above the surface).

        Where the ray is clearly above every cell that the sample would read (``bound``),
        returns 1.0 without sampling: only the sign of the gap is ever used.
        """
        u = t * e0 - o0
        v = t * e1 - o1
        wr = t * e2 - o2
        if inv_step > 0.0:  # step is a power of two: x * (1 / step) == x / step exactly
            gx = np.float32((u - u0) * inv_step)
            gy = np.float32((v0 - v) * inv_step)
        else:
            gx = np.float32((u - u0) / step)
            gy = np.float32((v0 - v) / step)
        # The sample reads cells [fy, fy + 2] x [fx, fx + 2] at most; bound[fy + 2, fx + 2]
        # is their highest height. The bilinear sum exceeds its largest term by rounding
        # only (< 1e-3 mm for heights within 1000 mm).
        fx = np.int64(np.floor(gx)) + 2
        fy = np.int64(np.floor(gy)) + 2
        if fx >= 0 and fx < bound.shape[1] and fy >= 0 and fy < bound.shape[0]:
            top = np.float64(bound[fy, fx])
        else:
            top = np.float64(cval)
        if wr - top > 0.01:
            return 1.0
        return wr - np.float64(bilinear(height, gx, gy, cval))

    @numba.njit(**opts)
    def march(ee, ta, tb, o, height, bound, u0, v0, step, ts, n_bisect, cval):
        """First crossing of each ray ``t * ee[i] - o`` into the height field (NaN: none).

        The ray is walked from ``ta`` to ``tb`` at the fractions ``ts``; the first step
        that goes from above the surface to on or below it is bisected ``n_bisect``
        times. ``bound`` (Gv + 3, Gu + 3): the highest height of the 3 x 3 cells from
        (row - 2, column - 2), ``cval`` off the grid (see :func:`height_bound`).

        Rays go in groups of ``B`` through each step together: one ray's steps depend on
        each other (a chain of latencies), a group's rays do not.
        """
        B = 16
        n = ee.shape[0]
        out = np.full(n, np.nan)
        mant, _ = math.frexp(step)
        inv_step = 1.0 / step if mant == 0.5 else -1.0
        cv = np.float32(cval)
        o0, o1, o2 = o[0], o[1], o[2]
        n_steps = ts.shape[0]
        lo = np.empty(B)
        hi = np.empty(B)
        prev = np.empty(B)
        active = np.zeros(B, dtype=np.bool_)
        for start in range(0, n, B):
            m = min(B, n - start)
            for j in range(m):
                i = start + j
                lo[j] = ta[i]
                hi[j] = np.nan
                prev[j] = gap(
                    ta[i],
                    ee[i, 0],
                    ee[i, 1],
                    ee[i, 2],
                    o0,
                    o1,
                    o2,
                    height,
                    bound,
                    u0,
                    v0,
                    step,
                    inv_step,
                    cv,
                )
                active[j] = True
            n_active = m
            for k in range(1, n_steps):
                if n_active == 0:
                    break
                s = ts[k]
                for j in range(m):
                    if not active[j]:
                        continue
                    i = start + j
                    t = ta[i] + s * (tb[i] - ta[i])
                    g = gap(
                        t,
                        ee[i, 0],
                        ee[i, 1],
                        ee[i, 2],
                        o0,
                        o1,
                        o2,
                        height,
                        bound,
                        u0,
                        v0,
                        step,
                        inv_step,
                        cv,
                    )
                    if prev[j] > 0 and g <= 0:
                        hi[j] = t
                        active[j] = False
                        n_active -= 1
                    else:
                        lo[j] = t
                        prev[j] = g
            for _ in range(n_bisect):
                for j in range(m):
                    if np.isnan(hi[j]):
                        continue
                    i = start + j
                    mid = 0.5 * (lo[j] + hi[j])
                    g = gap(
                        mid,
                        ee[i, 0],
                        ee[i, 1],
                        ee[i, 2],
                        o0,
                        o1,
                        o2,
                        height,
                        bound,
                        u0,
                        v0,
                        step,
                        inv_step,
                        cv,
                    )
                    above = g > 0
                    lo[j] = mid if above else lo[j]
                    hi[j] = hi[j] if above else mid
            for j in range(m):
                if not np.isnan(hi[j]):
                    out[start + j] = 0.5 * (lo[j] + hi[j])
        return out

    @numba.njit(inline="always", **opts)
    def clamp(i, n):
        return 0 if i < 0 else (n - 1 if i >= n else i)

    @numba.njit(**opts)
    def warp_lookup(slots, sources, cx, cy, shift_c, shift_r, scale):
        """The pixels that a similarity warp lands on the object, and their samples.

        Destination pixel (c, r) reads the source at ``((c - cx - shift_c) / scale + cx,
        (r - cy + shift_r) / scale + cy)`` (float32, as ``cv2.remap`` maps): ``slots``
        (H, W) at the nearest pixel (rounded half to even, as ``cv2.INTER_NEAREST``;
        -1: the wall) and ``sources`` (C, H, W) bilinearly with the border replicated.

        Returns the destination's flat indices (N,), the source slots (N,) and the
        samples (N, C), float32.
        """
        h, w = slots.shape
        n_ch = sources.shape[0]
        index = np.empty(h * w, dtype=np.int64)
        slot = np.empty(h * w, dtype=np.int64)
        values = np.empty((h * w, n_ch), dtype=np.float32)
        one = np.float32(1.0)
        n = 0
        for r in range(h):
            # (r - cy) in float32 as numpy does for a float32 grid and a Python float.
            y = np.float32((np.float64(np.float32(r) - np.float32(cy)) + shift_r) / scale + cy)
            yr = np.int64(np.rint(y))
            if yr < 0 or yr >= h:
                continue
            for c in range(w):
                x = np.float32((np.float64(np.float32(c) - np.float32(cx)) - shift_c) / scale + cx)
                xr = np.int64(np.rint(x))
                if xr < 0 or xr >= w:
                    continue
                s = slots[yr, xr]
                if s < 0:
                    continue
                index[n] = r * w + c
                slot[n] = np.int64(s)
                xi = np.int64(np.rint(x * np.float32(32.0)))
                yi = np.int64(np.rint(y * np.float32(32.0)))
                ax = np.float32(xi & 31) * np.float32(1.0 / 32.0)
                ay = np.float32(yi & 31) * np.float32(1.0 / 32.0)
                w0 = (one - ay) * (one - ax)
                w1 = (one - ay) * ax
                w2 = ay * (one - ax)
                w3 = ay * ax
                c0 = clamp(xi >> 5, w)
                c1 = clamp((xi >> 5) + 1, w)
                r0 = clamp(yi >> 5, h)
                r1 = clamp((yi >> 5) + 1, h)
                for k in range(n_ch):
                    acc = sources[k, r1, c1] * w3
                    acc = fma32(sources[k, r1, c0], w2, acc)
                    acc = fma32(sources[k, r0, c1], w1, acc)
                    values[n, k] = fma32(sources[k, r0, c0], w0, acc)
                n += 1
        return index[:n], slot[:n], values[:n]

    @numba.njit(inline="always", **opts)
    def dot3(a0, a1, a2, b0, b1, b2):
        # The order in which np.einsum("...i,...i->...") sums three products.
        return (a0 * b0 + a2 * b2) + a1 * b1

    @numba.njit(**opts)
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
            nl = dot3(nx, ny, nz, lx, ly, lz)
            nv = max(dot3(nx, ny, nz, vx, vy, vz), 1e-3)
            hx, hy, hz = lx + vx, ly + vy, lz + vz
            hn = max(np.sqrt((hx * hx + hy * hy) + hz * hz), 1e-12)
            hx, hy, hz = hx / hn, hy / hn, hz / hn
            nh = min(max(dot3(nx, ny, nz, hx, hy, hz), 1e-6), 1.0)
            vh = min(max(dot3(vx, vy, vz, hx, hy, hz), 1e-6), 1.0)
            m2 = roughness[i] * roughness[i]
            nh2 = nh * nh
            beckmann = np.exp((nh2 - 1.0) / (m2 * nh2)) / (np.pi * m2 * nh2 * nh2)
            geom = min(1.0, min(2 * nh * nv / vh, 2 * nh * max(nl, 0.0) / vh))
            fresnel = f0[i] + (1.0 - f0[i]) * math.pow(1.0 - vh, 5.0)
            spec = specular[i] * (fresnel / f0[i]) * beckmann * geom / (4.0 * nv)
            rad = albedo[i] * nl + spec if nl > 0 else 0.0
            out[i] = intensity / r2 * rad
        return out

    @numba.njit(**opts)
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

    return SimpleNamespace(
        sample=sample,
        march=march,
        warp_lookup=warp_lookup,
        shade=shade,
        sensor_codes=sensor_codes,
    )


def height_bound(height, cval):
    """Highest height (Gv + 3, Gu + 3) of the 3 x 3 cells from (row - 2, column - 2).

    Entry ``[fy + 2, fx + 2]`` bounds every cell that a bilinear sample at a point with
    ``floor`` coordinates (fx, fy) reads; cells off the grid count as ``cval``.
    """
    import numpy as np

    pad = np.pad(height, ((2, 3), (2, 3)), constant_values=cval)
    cols = np.maximum(np.maximum(pad[:, :-2], pad[:, 1:-1]), pad[:, 2:])
    return np.maximum(np.maximum(cols[:-2], cols[1:-1]), cols[2:])
