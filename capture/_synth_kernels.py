"""Compiled kernels of the synthetic booth's renderer (numba, compiled on first use).

The renderer's frames are reference data for many benchmarks, so these kernels compute
what the earlier numpy/OpenCV code computed, operation for operation:

- bilinear samples are OpenCV's ``cv2.remap`` (``INTER_LINEAR``, float32 image and maps,
  constant border) reproduced: coordinates rounded to 1/32 pixel, the four weights of
  that grid, and the sum ``((p11 w3 + p10 w2) + p01 w1) + p00 w0`` with fused
  multiply-adds, as OpenCV's build evaluates it;
- the ray march over the face's height field walks the same 36 steps and 10 bisection
  steps per ray as the vectorised version, but stops a ray at its first crossing (the
  vectorised code computed, and discarded, the remaining steps).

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
    def gap(t, e0, e1, e2, o0, o1, o2, height, u0, v0, step, inv_step, cval):
        # Ray height minus surface height (> 0 above the surface) at ray parameter t.
        u = t * e0 - o0
        v = t * e1 - o1
        wr = t * e2 - o2
        if inv_step > 0.0:  # step is a power of two: x * (1 / step) == x / step exactly
            gx = np.float32((u - u0) * inv_step)
            gy = np.float32((v0 - v) * inv_step)
        else:
            gx = np.float32((u - u0) / step)
            gy = np.float32((v0 - v) / step)
        return wr - np.float64(bilinear(height, gx, gy, cval))

    @numba.njit(**opts)
    def march(ee, ta, tb, o, height, u0, v0, step, ts, n_bisect, cval):
        """First crossing of each ray ``t * ee[i] - o`` into the height field (NaN: none).

        The ray is walked from ``ta`` to ``tb`` at the fractions ``ts``; the first step
        that goes from above the surface to on or below it is bisected ``n_bisect``
        times.
        """
        n = ee.shape[0]
        out = np.full(n, np.nan)
        mant, _ = math.frexp(step)
        inv_step = 1.0 / step if mant == 0.5 else -1.0
        cv = np.float32(cval)
        o0, o1, o2 = o[0], o[1], o[2]
        for i in range(n):
            e0, e1, e2 = ee[i, 0], ee[i, 1], ee[i, 2]
            a = ta[i]
            b = tb[i]
            lo = a
            prev = gap(a, e0, e1, e2, o0, o1, o2, height, u0, v0, step, inv_step, cv)
            hi = np.nan
            for k in range(1, ts.shape[0]):
                t = a + ts[k] * (b - a)
                g = gap(t, e0, e1, e2, o0, o1, o2, height, u0, v0, step, inv_step, cv)
                if prev > 0 and g <= 0:
                    hi = t
                    break
                lo = t
                prev = g
            if np.isnan(hi):
                continue
            for _ in range(n_bisect):
                mid = 0.5 * (lo + hi)
                if gap(mid, e0, e1, e2, o0, o1, o2, height, u0, v0, step, inv_step, cv) > 0:
                    lo = mid
                else:
                    hi = mid
            out[i] = 0.5 * (lo + hi)
        return out

    return SimpleNamespace(sample=sample, march=march)
