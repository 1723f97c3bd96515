"""Multigrid-preconditioned conjugate gradients for weighted grid Laplacians.

The systems solved here are those of :func:`reconstruct.integrate`: a weighted graph
Laplacian on the 4-neighbour grid (edge weights ``wx`` between horizontal neighbours,
``wy`` between vertical neighbours) plus a non-negative diagonal ``mass`` (the anchors
that make every connected component non-singular)::

    (A x)[i, j] = d[i, j] x[i, j] - sum over neighbours q of w(p, q) x[q],
    d[i, j] = mass[i, j] + sum over neighbours q of w(p, q).

Pixels with ``d == 0`` are inactive (outside the domain); they keep the value 0.

The preconditioner is one symmetric V-cycle of a geometric multigrid with 2x2
aggregation: the coarse unknown of a 2x2 block is the common value of its four
pixels (piecewise-constant prolongation ``P``), the coarse operator is the Galerkin
product ``P.T @ A @ P`` - again a weighted grid Laplacian, whose edge weights are the
sums of the fine edge weights between two blocks - and the smoother is red-black
Gauss-Seidel (red then black before the coarse correction, black then red after it,
so that the V-cycle is a symmetric positive definite operator). A V-cycle alone is
not a reliable solver on masked domains with weak edges; as a CG preconditioner it
is. Two implementations exist: numba kernels (compiled lazily on first call) and a
numpy reference with the same arithmetic.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["GridLaplacian", "pcg_multigrid"]

_COARSEST = 64  # a level with at most this many pixels is solved exactly

# --------------------------------------------------------------------------- numpy kernels


def _neighbour_sum_np(x, wx, wy):
    s = np.zeros_like(x)
    if x.shape[1] > 1:
        s[:, :-1] += wx * x[:, 1:]
        s[:, 1:] += wx * x[:, :-1]
    if x.shape[0] > 1:
        s[:-1, :] += wy * x[1:, :]
        s[1:, :] += wy * x[:-1, :]
    return s


def _matvec_np(x, wx, wy, d, out):
    np.subtract(d * x, _neighbour_sum_np(x, wx, wy), out=out)
    return out


def _sweep_np(x, f, wx, wy, dinv, colour_mask):
    s = _neighbour_sum_np(x, wx, wy)
    x[colour_mask] = ((f + s) * dinv)[colour_mask]


def _restrict_np(r, out):
    h, w = r.shape
    out[...] = 0.0
    out[: (h + 1) // 2, : (w + 1) // 2] += r[0::2, 0::2]
    out[: h // 2, : (w + 1) // 2] += r[1::2, 0::2]
    out[: (h + 1) // 2, : w // 2] += r[0::2, 1::2]
    out[: h // 2, : w // 2] += r[1::2, 1::2]


def _prolong_add_np(x, xc, scale, active):
    h, w = x.shape
    up = np.repeat(np.repeat(xc, 2, axis=0), 2, axis=1)[:h, :w]
    x += scale * up * active


# --------------------------------------------------------------------------- numba kernels

_NB = {}


def _numba_kernels():
    """Compile (once, lazily) and return the numba kernels."""
    if _NB:
        return _NB
    njit = numba.njit(cache=True, nogil=True, fastmath=False)

    @njit
    def sweep(x, f, wx, wy, dinv, colour):
        h, w = x.shape
        for i in range(h):
            j0 = (i + colour) % 2
            for j in range(j0, w, 2):
                di = dinv[i, j]
                if di == 0.0:
                    continue
                s = f[i, j]
                if j > 0:
                    s += wx[i, j - 1] * x[i, j - 1]
                if j < w - 1:
                    s += wx[i, j] * x[i, j + 1]
                if i > 0:
                    s += wy[i - 1, j] * x[i - 1, j]
                if i < h - 1:
                    s += wy[i, j] * x[i + 1, j]
                x[i, j] = s * di

    @njit
    def matvec(x, wx, wy, d, out):
        h, w = x.shape
        for i in range(h):
            for j in range(w):
                s = d[i, j] * x[i, j]
                if j > 0:
                    s -= wx[i, j - 1] * x[i, j - 1]
                if j < w - 1:
                    s -= wx[i, j] * x[i, j + 1]
                if i > 0:
                    s -= wy[i - 1, j] * x[i - 1, j]
                if i < h - 1:
                    s -= wy[i, j] * x[i + 1, j]
                out[i, j] = s
        return out

    @njit
    def residual_restrict(x, f, wx, wy, d, out):
        """out = P.T (f - A x), the restricted residual."""
        h, w = x.shape
        out[...] = 0.0
        for i in range(h):
            for j in range(w):
                if d[i, j] == 0.0:
                    continue
                s = f[i, j] - d[i, j] * x[i, j]
                if j > 0:
                    s += wx[i, j - 1] * x[i, j - 1]
                if j < w - 1:
                    s += wx[i, j] * x[i, j + 1]
                if i > 0:
                    s += wy[i - 1, j] * x[i - 1, j]
                if i < h - 1:
                    s += wy[i, j] * x[i + 1, j]
                out[i // 2, j // 2] += s

    @njit
    def prolong_add(x, xc, scale, d):
        h, w = x.shape
        for i in range(h):
            for j in range(w):
                if d[i, j] != 0.0:
                    x[i, j] += scale * xc[i // 2, j // 2]

    _NB.update(
        sweep=sweep, matvec=matvec, residual_restrict=residual_restrict, prolong_add=prolong_add
    )
    return _NB


# --------------------------------------------------------------------------- hierarchy


def _coarsen(wx, wy, mass):
    """Galerkin coarse operator of 2x2 aggregation: sums of the fine edges between blocks."""
    h, w = mass.shape
    hc, wc = (h + 1) // 2, (w + 1) // 2
    mc = np.zeros((hc, wc))
    _restrict_np(mass, mc)
    # horizontal fine edges leaving block column J to J+1 are fine columns 2J+1 -> 2J+2
    wxc = np.zeros((hc, max(wc - 1, 0)))
    if wc > 1:
        cols = wx[:, 1::2][:, : wc - 1]  # fine edge (i, 2J+1) joins columns 2J+1 and 2J+2
        wxc[: (h + 1) // 2, :] += cols[0::2]
        wxc[: h // 2, :] += cols[1::2]
    wyc = np.zeros((max(hc - 1, 0), wc))
    if hc > 1:
        rows = wy[1::2, :][: hc - 1]
        wyc[:, : (w + 1) // 2] += rows[:, 0::2]
        wyc[:, : w // 2] += rows[:, 1::2]
    return wxc, wyc, mc


def _diagonal(wx, wy, mass):
    d = mass.copy()
    if wx.size:
        d[:, :-1] += wx
        d[:, 1:] += wx
    if wy.size:
        d[:-1, :] += wy
        d[1:, :] += wy
    return d


class GridLaplacian:
    """A weighted grid Laplacian with its multigrid hierarchy.

    Parameters
    ----------
    wx : ndarray of shape (H, W - 1)
        Non-negative weights of the edges between pixels (i, j) and (i, j + 1).
    wy : ndarray of shape (H - 1, W)
        Non-negative weights of the edges between pixels (i, j) and (i + 1, j).
    mass : ndarray of shape (H, W)
        Non-negative diagonal term; every connected component needs a positive entry.
    implementation : {"numba", "numpy"}
        Which kernels run.
    """

    def __init__(self, wx, wy, mass, *, implementation="numba"):
        self.implementation = implementation
        self.levels = []
        wx = np.ascontiguousarray(wx, dtype=np.float64)
        wy = np.ascontiguousarray(wy, dtype=np.float64)
        mass = np.ascontiguousarray(mass, dtype=np.float64)
        while True:
            d = _diagonal(wx, wy, mass)
            dinv = np.zeros_like(d)
            np.divide(1.0, d, out=dinv, where=d > 0)
            h, w = d.shape
            colour = (np.add.outer(np.arange(h), np.arange(w)) % 2).astype(bool)
            self.levels.append(
                {
                    "wx": wx,
                    "wy": wy,
                    "d": d,
                    "dinv": dinv,
                    "active": (d > 0).astype(np.float64),
                    "red": ~colour,
                    "black": colour,
                }
            )
            if h * w <= _COARSEST or (h == 1 and w == 1):
                break
            wx, wy, mass = _coarsen(wx, wy, mass)
        last = self.levels[-1]
        self._coarse_inverse = _dense_inverse(last["wx"], last["wy"], last["d"])

    @property
    def shape(self):
        return self.levels[0]["d"].shape

    def matvec(self, x, out=None):
        """Return ``A @ x`` for ``x`` of shape (H, W)."""
        lev = self.levels[0]
        if out is None:
            out = np.empty_like(x)
        if self.implementation == "numba":
            return _numba_kernels()["matvec"](x, lev["wx"], lev["wy"], lev["d"], out)
        return _matvec_np(x, lev["wx"], lev["wy"], lev["d"], out)

    def vcycle(self, f, *, smooth=1, coarse_scale=1.0):
        """Apply the symmetric V-cycle preconditioner to ``f`` (initial guess zero)."""
        return self._vcycle(0, f, smooth, coarse_scale)

    def _vcycle(self, k, f, smooth, coarse_scale):
        lev = self.levels[k]
        if k == len(self.levels) - 1:
            return (self._coarse_inverse @ f.ravel()).reshape(f.shape)
        x = np.zeros_like(f)
        hc, wc = self.levels[k + 1]["d"].shape
        fc = np.empty((hc, wc))
        if self.implementation == "numba":
            nb = _numba_kernels()
            for _ in range(smooth):
                nb["sweep"](x, f, lev["wx"], lev["wy"], lev["dinv"], 0)
                nb["sweep"](x, f, lev["wx"], lev["wy"], lev["dinv"], 1)
            nb["residual_restrict"](x, f, lev["wx"], lev["wy"], lev["d"], fc)
            xc = self._vcycle(k + 1, fc, smooth, coarse_scale)
            nb["prolong_add"](x, xc, coarse_scale, lev["d"])
            for _ in range(smooth):
                nb["sweep"](x, f, lev["wx"], lev["wy"], lev["dinv"], 1)
                nb["sweep"](x, f, lev["wx"], lev["wy"], lev["dinv"], 0)
            return x
        for _ in range(smooth):
            _sweep_np(x, f, lev["wx"], lev["wy"], lev["dinv"], lev["red"])
            _sweep_np(x, f, lev["wx"], lev["wy"], lev["dinv"], lev["black"])
        r = f - _matvec_np(x, lev["wx"], lev["wy"], lev["d"], np.empty_like(x))
        r *= lev["active"]
        _restrict_np(r, fc)
        xc = self._vcycle(k + 1, fc, smooth, coarse_scale)
        _prolong_add_np(x, xc, coarse_scale, lev["active"])
        for _ in range(smooth):
            _sweep_np(x, f, lev["wx"], lev["wy"], lev["dinv"], lev["black"])
            _sweep_np(x, f, lev["wx"], lev["wy"], lev["dinv"], lev["red"])
        return x


def _dense_inverse(wx, wy, d):
    """Inverse of the (tiny) coarsest operator; inactive pixels map to zero."""
    h, w = d.shape
    n = h * w
    a = np.diag(d.ravel()).astype(np.float64)
    idx = np.arange(n).reshape(h, w)
    if wx.size:
        p, q = idx[:, :-1].ravel(), idx[:, 1:].ravel()
        a[p, q] -= wx.ravel()
        a[q, p] -= wx.ravel()
    if wy.size:
        p, q = idx[:-1, :].ravel(), idx[1:, :].ravel()
        a[p, q] -= wy.ravel()
        a[q, p] -= wy.ravel()
    active = d.ravel() > 0
    inv = np.zeros((n, n))
    if active.any():
        sub = a[np.ix_(active, active)]
        inv[np.ix_(active, active)] = np.linalg.inv(sub)
    return inv


def pcg_multigrid(
    op: GridLaplacian,
    f,
    x0=None,
    *,
    tol=1e-6,
    maxiter=200,
    smooth=1,
    coarse_scale=2.0,
):
    """Solve ``A x = f`` by conjugate gradients preconditioned with one V-cycle.

    Parameters
    ----------
    op : GridLaplacian
        The operator ``A`` and its hierarchy.
    f : ndarray of shape (H, W)
        Right-hand side; entries at inactive pixels are ignored.
    x0 : ndarray of shape (H, W), optional
        Initial guess (zero by default).
    tol : float
        Stop when ``||f - A x|| <= tol * ||f||``.
    maxiter : int
        Maximum number of CG iterations.
    smooth : int
        Red-black Gauss-Seidel sweeps before and after each coarse correction.
    coarse_scale : float
        Factor on the coarse correction (values above 1 compensate the stiffness of
        piecewise-constant aggregation; the V-cycle stays symmetric). On 640x480
        face masks 2 takes about 11 iterations to 1e-6 where 1 takes about 50.

    Returns
    -------
    x : ndarray of shape (H, W)
        The solution, zero at inactive pixels.
    info : dict
        ``iterations``, ``relative_residual``, ``converged`` and ``implementation``.
    """
    active = op.levels[0]["active"]
    f = np.ascontiguousarray(f, dtype=np.float64) * active
    x = np.zeros_like(f) if x0 is None else np.ascontiguousarray(x0, dtype=np.float64) * active
    norm_f = float(np.linalg.norm(f))
    info = {"iterations": 0, "relative_residual": 0.0, "converged": True}
    info["implementation"] = op.implementation
    if norm_f == 0.0:
        return np.zeros_like(f), info
    q = np.empty_like(f)
    r = f - op.matvec(x, q)
    rel = float(np.linalg.norm(r)) / norm_f
    if rel <= tol:
        info["relative_residual"] = rel
        return x, info
    z = op.vcycle(r, smooth=smooth, coarse_scale=coarse_scale)
    p = z.copy()
    rz = float(np.vdot(r, z))
    it = 0
    while it < maxiter:
        it += 1
        op.matvec(p, q)
        pq = float(np.vdot(p, q))
        if pq <= 0.0:
            break
        alpha = rz / pq
        x += alpha * p
        r -= alpha * q
        rel = float(np.linalg.norm(r)) / norm_f
        if rel <= tol:
            break
        z = op.vcycle(r, smooth=smooth, coarse_scale=coarse_scale)
        rz_new = float(np.vdot(r, z))
        p *= rz_new / rz
        p += z
        rz = rz_new
    info.update(iterations=it, relative_residual=rel, converged=rel <= tol)
    return x, info
