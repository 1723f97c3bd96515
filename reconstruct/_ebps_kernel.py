"""The compiled EBPS pixel kernel: frames in, normals, albedo and residual out, in one pass.

One numba function reads the frames where they lie (``(m, H, W)``, any strides, float32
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
   entry nearest the current normal (a precomputed grid over the normal's (x, y));
4. with near lights, corrects ``S`` for the light falloff and the rotation of each
   light's direction between the calibration sphere and the pixel's 3-D point
   (``reconstruct._nearlight``), each time at the entry nearest the current normal,
   and steps again.

It compiles on first call (never at import). The numpy references are the brute-force
path of :meth:`reconstruct.SignatureTable.lookup` and ``reconstruct._nearlight``.
"""

from __future__ import annotations

_KERNEL = None


def get_kernel():
    """The compiled kernel (compiled on the first call, cached on disk by numba)."""
    global _KERNEL
    if _KERNEL is None:
        _KERNEL = _build()
    return _KERNEL


def _build():
    import numba
    import numpy as np

    jit = numba.njit(cache=True, nogil=True, error_model="numpy")

    @numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
    def dot_sig(s, sig, k, m):
        d = 0.0
        for j in range(m):
            d += s[j] * sig[k, j]
        return d

    @numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
    def nearest_exact(s, m, seed, chart, origin, cell, gy, gx, starts, sig, nbr, max_ring):
        """Exact nearest entry (sorted index) to the unit signature ``s``."""
        k = seed
        best = dot_sig(s, sig, k, m)
        n_nbr = nbr.shape[1]
        for _ in range(1024):
            bk = -1
            for q in range(n_nbr):
                j = nbr[k, q]
                d = dot_sig(s, sig, j, m)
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
                d = dot_sig(s, sig, q, m)
                if d > best:
                    best = d
                    k = q
        return k

    @numba.njit(cache=True, nogil=True, inline="always", error_model="numpy")
    def entry_of_normal(nx, ny, n_cells, n_seed):
        ix = min(max(int((nx + 1.0) * 0.5 * n_cells), 0), n_cells - 1)
        iy = min(max(int((ny + 1.0) * 0.5 * n_cells), 0), n_cells - 1)
        return n_seed[iy * n_cells + ix]

    @jit
    def kernel(
        frames,
        region,
        dark,
        min_lit,
        chart,
        origin,
        cell,
        gy,
        gx,
        starts,
        sig,
        rec,
        nbr,
        f_cell,
        f_gy,
        f_gx,
        f_seed,
        f_ambiguous,
        n_cells,
        n_seed,
        max_step,
        n_steps,
        exact,
        max_ring,
        near,
        lpos,
        s_centre,
        s_radius,
        focal,
        ppx,
        ppy,
        depth,
        near_iter,
        out_n,
        out_a,
        out_r,
        out_valid,
        out_nlit,
        out_idx,
        want_idx,
    ):
        m, h, w = frames.shape
        # offsets in an entry's record (see SignatureTable._ensure_grid)
        o_n = m
        o_e = m + 3
        o_p = m + 9
        o_j = 3 * m + 9
        o_l = 5 * m + 9
        o_t = 5 * m + 12
        raw = np.empty(m)
        s = np.empty(m)
        rp2 = np.empty(m)
        rot = np.empty(m)
        lhat = np.empty((m, 3))
        const_depth = depth.shape[0] == 1 and depth.shape[1] == 1
        nan = np.nan
        for r in range(h):
            for c in range(w):
                n_lit = 0
                finite = True
                for j in range(m):
                    x = frames[j, r, c]
                    raw[j] = x
                    if not np.isfinite(x):
                        finite = False
                    elif x > dark:
                        n_lit += 1
                out_nlit[r, c] = n_lit
                ok = region[r, c] and finite and n_lit >= min_lit
                out_valid[r, c] = ok
                if not ok:
                    out_n[r, c, 0] = nan
                    out_n[r, c, 1] = nan
                    out_n[r, c, 2] = nan
                    out_a[r, c] = nan
                    out_r[r, c] = nan
                    if want_idx:
                        out_idx[r, c] = -1
                    continue
                if near:
                    z = depth[0, 0] if const_depth else depth[r, c]
                    px = (c - ppx) / focal * z
                    py = -(r - ppy) / focal * z
                    pz = -z
                    for j in range(m):
                        lx = lpos[j, 0] - px
                        ly = lpos[j, 1] - py
                        lz = lpos[j, 2] - pz
                        r2 = lx * lx + ly * ly + lz * lz
                        rp2[j] = r2
                        il = 1.0 / np.sqrt(r2)
                        lhat[j, 0] = lx * il
                        lhat[j, 1] = ly * il
                        lhat[j, 2] = lz * il
                        # first pass: falloff relative to the sphere's front point
                        ox = lpos[j, 0] - s_centre[0]
                        oy = lpos[j, 1] - s_centre[1]
                        oz = lpos[j, 2] - s_centre[2] - s_radius
                        s[j] = raw[j] * r2 / (ox * ox + oy * oy + oz * oz)
                else:
                    for j in range(m):
                        s[j] = raw[j]
                nrm = 0.0
                for j in range(m):
                    nrm += s[j] * s[j]
                nrm = np.sqrt(nrm)
                inv = 1.0 / nrm if nrm > 0 else 0.0
                u = 0.0
                v = 0.0
                for j in range(m):
                    s[j] *= inv
                    u += chart[0, j] * s[j]
                    v += chart[1, j] * s[j]
                ix = min(max(int(np.floor((u - origin[0]) / f_cell)), 0), f_gx - 1)
                iy = min(max(int(np.floor((v - origin[1]) / f_cell)), 0), f_gy - 1)
                k = f_seed[iy * f_gx + ix]
                if exact or f_ambiguous[iy * f_gx + ix]:
                    k = nearest_exact(
                        s, m, k, chart, origin, cell, gy, gx, starts, sig, nbr, max_ring
                    )
                total = n_steps + (near_iter if near else 0)
                d0 = 0.0
                d1 = 0.0
                nx = rec[k, o_n]
                ny = rec[k, o_n + 1]
                nz = rec[k, o_n + 2]
                for step_i in range(total):
                    if step_i > 0:
                        k2 = entry_of_normal(nx, ny, n_cells, n_seed)
                        # descend to the entry nearest the normal (the grid's is close)
                        bd = nx * rec[k2, o_n] + ny * rec[k2, o_n + 1] + nz * rec[k2, o_n + 2]
                        for _ in range(64):
                            bk = -1
                            for q in range(nbr.shape[1]):
                                j2 = nbr[k2, q]
                                dq = (
                                    nx * rec[j2, o_n]
                                    + ny * rec[j2, o_n + 1]
                                    + nz * rec[j2, o_n + 2]
                                )
                                if dq > bd:
                                    bd = dq
                                    bk = j2
                            if bk < 0:
                                break
                            k2 = bk
                        if near and step_i >= n_steps:
                            k = k2
                            # correct S for the pixel's light geometry at entry k
                            qx = s_centre[0] + s_radius * rec[k, o_n]
                            qy = s_centre[1] + s_radius * rec[k, o_n + 1]
                            qz = s_centre[2] + s_radius * rec[k, o_n + 2]
                            an = 0.0
                            sn2 = 0.0
                            for j in range(m):
                                ox = lpos[j, 0] - qx
                                oy = lpos[j, 1] - qy
                                oz = lpos[j, 2] - qz
                                o2 = ox * ox + oy * oy + oz * oz
                                io = 1.0 / np.sqrt(o2)
                                ox *= io
                                oy *= io
                                oz *= io
                                ax = lhat[j, 0]
                                ay = lhat[j, 1]
                                az = lhat[j, 2]
                                # rotation vector from the pixel's light direction to the
                                # sphere point's
                                wx = ay * oz - az * oy
                                wy = az * ox - ax * oz
                                wz = ax * oy - ay * ox
                                # angle / sin(angle) = 1 + sin^2 / 6 + O(sin^4); the
                                # angles are a few degrees
                                sc = 1.0 + (wx * wx + wy * wy + wz * wz) / 6.0
                                t = sc * (
                                    wx * rec[k, o_t + 3 * j]
                                    + wy * rec[k, o_t + 3 * j + 1]
                                    + wz * rec[k, o_t + 3 * j + 2]
                                )
                                rot[j] = t
                                a = rec[k, o_l] * rec[k, j] + t
                                an += a * a
                                x = raw[j] * rp2[j] / o2
                                s[j] = x
                                sn2 += x * x
                            rho = np.sqrt(sn2 / an) if an > 0 else 0.0
                            nrm = 0.0
                            for j in range(m):
                                x = s[j] - rho * rot[j]
                                s[j] = x
                                nrm += x * x
                            nrm = np.sqrt(nrm)
                            inv = 1.0 / nrm if nrm > 0 else 0.0
                            for j in range(m):
                                s[j] *= inv
                        elif k2 == k:
                            continue
                        else:
                            k = k2
                    d0 = 0.0
                    d1 = 0.0
                    for j in range(m):
                        dj = s[j] - rec[k, j]
                        d0 += rec[k, o_p + j] * dj
                        d1 += rec[k, o_p + m + j] * dj
                    step = np.sqrt(d0 * d0 + d1 * d1)
                    if step > max_step:
                        d0 *= max_step / step
                        d1 *= max_step / step
                    nx = rec[k, o_n] + d0 * rec[k, o_e] + d1 * rec[k, o_e + 3]
                    ny = rec[k, o_n + 1] + d0 * rec[k, o_e + 1] + d1 * rec[k, o_e + 4]
                    nz = rec[k, o_n + 2] + d0 * rec[k, o_e + 2] + d1 * rec[k, o_e + 5]
                    ln = 1.0 / np.sqrt(nx * nx + ny * ny + nz * nz)
                    nx *= ln
                    ny *= ln
                    nz *= ln
                if want_idx:
                    out_idx[r, c] = k
                out_n[r, c, 0] = nx
                out_n[r, c, 1] = ny
                out_n[r, c, 2] = nz
                res = 0.0
                for j in range(m):
                    dj = s[j] - rec[k, j] - rec[k, o_j + j] * d0 - rec[k, o_j + m + j] * d1
                    res += dj * dj
                out_r[r, c] = np.sqrt(res)
                lnorm = rec[k, o_l] + rec[k, o_l + 1] * d0 + rec[k, o_l + 2] * d1
                if lnorm <= 0:
                    lnorm = rec[k, o_l]
                out_a[r, c] = nrm / lnorm

    return kernel
