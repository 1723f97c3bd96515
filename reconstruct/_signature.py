"""The signature table and its fast look-up.

A pixel of albedo ``rho`` and normal ``n`` shows ``S = rho * L(n)`` under the ``m``
lights, so its *signature* ``s = S / ||S||`` depends on ``n`` only. The table holds
normals spread uniformly over the visible hemisphere (a Fibonacci lattice) and their
signatures ``t = L(n) / ||L(n)||``, with ``L`` the fitted shading model.

Look-up (``method="grid-exact"``)
    The signatures form a 2-D surface in the positive orthant of R^m. They are projected
    on the plane of their two principal directions (an orthonormal 2 x m matrix ``P``),
    and a uniform grid of that chart holds the entries of each cell (the 2-D hashing
    idea of Saracchini et al. 2011). Because ``P`` has orthonormal rows it shortens no
    distance more than it is: ``|P s - P t| <= |s - t|``. So after searching the cells
    around ``P s`` and finding a best distance ``d``, any entry closer than ``d`` must
    project within ``d`` of ``P s``; when the searched block of cells contains that disc
    the answer is the *exact* nearest entry, otherwise the block grows by one ring of
    cells. Where the surface folds over in the chart (near the horizon, very different
    normals have nearly the same chart position) the search simply visits more entries;
    it is never wrong. In the compiled kernel (``reconstruct._ebps_kernel``) a descent
    of the table's neighbour graph from a precomputed seed first brings ``d`` close to
    its final value, so one scan of the cells within ``d`` certifies it.
    ``method="brute"`` is the reference: one BLAS product with the whole table.

Seeded look-up (``method="grid"``, the fast default)
    A finer grid of the same chart stores, per cell, the entry nearest its centre in the
    chart. The query starts from its cell's entry, except in cells flagged *ambiguous*
    at build time (entries whose normals differ from the seed's by more than a few
    table spacings project near the cell: the fold near the horizon), which get the
    exact search. The refinement below then removes the table's quantization, whether
    the start is the nearest entry or its neighbour (tested against the exact inverse).

Refinement (``refine=``)
    ``"affine"``: one Gauss-Newton step on the continuous fitted model, precomputed per
    entry: with ``J_k`` the Jacobian of the signature with respect to two tangent
    coordinates at the entry's normal, ``delta = pinv(J_k) (s - t_k)``. This removes the
    table's quantization (about 0.6 degrees for 10,000 entries) at the cost of a 2 x m
    product. ``"gauss-newton"``: iterate full Gauss-Newton steps on the model (numpy; used
    as the "exact inverse" of the fitted model and where accuracy matters more than
    speed). ``"none"``: the entry's normal.

Axis convention: x to the image's right, y up, z toward the camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from _checks import check_array, check_option
from reconstruct._ebps_kernel import get_kernel, get_scan_kernel, record_offsets
from reconstruct._shading import _check_coefficients, _check_degree, monomial_basis

LOOKUP_METHODS = ("grid", "grid-exact", "brute")
REFINE_METHODS = ("affine", "gauss-newton", "none")
IMPLEMENTATIONS = ("numba", "numpy")
N_NEIGHBOURS = 8  # neighbour graph of the table (hemisphere neighbours of each entry)
SEED_REFINEMENT = 2  # fine seed cells per coarse cell side
AMBIGUITY_K = 32  # entries checked around each fine cell ...
AMBIGUITY_RADIUS = 2.0  # ... within this many coarse cells in the chart ...
AMBIGUITY_SPACINGS = 6.0  # ... whose normals differ from the seed's by more (table spacings)
NORMAL_GRID_FRACTION = 0.5  # cell of the normal grid, in table spacings

# What SignatureTable.lookup_state holds: the table, its per-entry derivatives and the
# grid's arrays; the grid's numbers and shapes, restored to the types the kernels expect.
_TABLE_ARRAYS = ("coefficients", "normals", "signatures", "norms")
_AUX_ARRAYS = ("jt", "jl", "e1", "e2", "pinv", "gnorm")
_GRID_NUMBERS = {"cell": float, "f_cell": float, "n_cells": int}
_GRID_SHAPES = ("shape", "f_shape")


def _working_dtype(frames_dtype):
    """The compiled kernels' working precision for frames of ``frames_dtype``.

    float32 frames are computed in float32: their outputs are float32, and the
    unit-signature and near-light stages then run eight pixels per vector instruction
    instead of four, with half the memory per table record. The look-up's error budget
    (0.3 deg) is four orders of magnitude above float32's rounding; the certifying exact
    search stays in float64. Frames of any other dtype are computed in float64.
    """
    return np.dtype(np.float32) if np.dtype(frames_dtype) == np.float32 else np.dtype(np.float64)


def _row_spans(region):
    """Per row of ``region`` (H, W), the columns ``[first, last + 1)`` of its pixels.

    ``(0, 0)`` for a row without any; a (1, 1) region stands for every pixel (one row
    of an unbounded span). The kernel visits only these spans for the near-light flags.
    """
    if region.shape == (1, 1):
        return np.array([[0, np.iinfo(np.int64).max // 2 if region[0, 0] else 0]])
    w = region.shape[1]
    first = np.argmax(region, axis=1)
    stop = w - np.argmax(region[:, ::-1], axis=1)
    spans = np.stack([first, stop], axis=1).astype(np.int64)
    spans[~region.any(axis=1)] = 0
    return np.ascontiguousarray(spans)


def _threshold_below(value, dtype):
    """``value`` in ``dtype``, rounded down: for any ``x`` of ``dtype``, ``x > it`` iff ``x > value``.

    The kernels compare the frames with the dark threshold in their working precision
    (a float32 comparison instead of a conversion per value); rounding down keeps the
    comparison exactly that with the float64 threshold.
    """
    t = np.asarray(value, dtype=dtype)[()]
    if float(t) > value:  # in float64: numpy compares a float32 with a Python float in float32
        t = np.nextafter(t, dtype.type(-np.inf))
    return t


def fibonacci_hemisphere(n: int) -> np.ndarray:
    """``n`` unit normals spread uniformly (equal area) over the hemisphere z > 0.

    Returns
    -------
    normals : ndarray of shape (n, 3)
        x right, y up, z toward the camera; ``z`` runs from near 1 down to near 0.
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 10:
        raise ValueError(f"table_size must be an integer >= 10; got {n!r}")
    k = np.arange(n, dtype=np.float64)
    z = 1.0 - (k + 0.5) / n
    r = np.sqrt(np.clip(1 - z**2, 0, None))
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _tangent_frames(normals):
    """Two unit tangents per normal, orthogonal to it and to each other: (P, 3) each."""
    a = np.zeros_like(normals)
    use_x = np.abs(normals[:, 0]) < 0.9
    a[use_x, 0] = 1.0
    a[~use_x, 1] = 1.0
    e1 = np.cross(a, normals)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(normals, e1)
    return e1, e2


def shading_and_jacobian(coefficients, degree, normals):
    """The clipped shading ``L(n)`` and its derivative with respect to ``n``.

    Returns
    -------
    shading : ndarray of shape (P, m)
    jacobian : ndarray of shape (P, m, 3)
        Zero for lights whose shading is clipped at 0.
    """
    basis, grad = monomial_basis(normals, degree, derivatives=True)
    raw = basis @ coefficients.T  # (P, m)
    jac = np.einsum("pbk,mb->pmk", grad, coefficients)
    lit = raw > 0
    return np.where(lit, raw, 0.0), jac * lit[:, :, None]


def _signature_jacobian(coefficients, degree, normals):
    """Signatures, shading norms and tangent Jacobians at ``normals``.

    Returns t (P, m), norm (P,), Jt (P, m, 2) of the normalised signature, JL (P, m, 2) of
    the shading, and the tangent frames e1, e2 (P, 3).
    """
    shading, jac = shading_and_jacobian(coefficients, degree, normals)
    norm = np.linalg.norm(shading, axis=1)
    safe = np.where(norm > 0, norm, 1.0)
    t = shading / safe[:, None]
    e1, e2 = _tangent_frames(normals)
    jl = np.stack(
        [np.einsum("pmk,pk->pm", jac, e1), np.einsum("pmk,pk->pm", jac, e2)], axis=2
    )  # (P, m, 2)
    proj = jl - t[:, :, None] * np.einsum("pm,pmj->pj", t, jl)[:, None, :]
    jt = proj / safe[:, None, None]
    return t, norm, jt, jl, e1, e2


def _chart_cells(t, cell_factor):
    """The signatures' 2-D chart and its cells (about one entry per cell).

    Returns ``(chart, uv, lo, span, cell, (gy, gx), order, starts)``: the chart's
    (2, m) orthonormal rows, the entries' chart coordinates, the bounding box's corner
    and size, the cell side and the grid's shape, the entries sorted by cell and the
    start of each cell in that order.
    """
    centred = t - t.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    chart = np.ascontiguousarray(vt[:2])  # (2, m), orthonormal rows
    uv = t @ chart.T
    lo = uv.min(axis=0)
    span = np.maximum(uv.max(axis=0) - lo, 1e-12)
    n = t.shape[0]
    # about one entry per cell over the chart's bounding box
    cell = float(np.sqrt(span[0] * span[1] / n)) * cell_factor
    gx = max(1, int(np.ceil(span[0] / cell)))
    gy = max(1, int(np.ceil(span[1] / cell)))
    ix = np.clip(((uv[:, 0] - lo[0]) / cell).astype(np.int64), 0, gx - 1)
    iy = np.clip(((uv[:, 1] - lo[1]) / cell).astype(np.int64), 0, gy - 1)
    cid = iy * gx + ix
    order = np.argsort(cid, kind="stable")
    starts = np.searchsorted(cid[order], np.arange(gx * gy + 1)).astype(np.int64)
    return chart, uv, lo, span, cell, (gy, gx), order, starts


def _fine_seeds(uv, lo, span, cell, normals):
    """Fine seed grid: the chart-nearest entry of each fine cell's centre.

    Returns ``(f_cell, (fgy, fgx), seed, ambiguous)``; a fine cell is ambiguous when
    entries whose normals are far from the seed's project near it (the chart folds or
    is strongly compressed there).
    """
    f_cell = cell / SEED_REFINEMENT
    fgx = max(1, int(np.ceil(span[0] / f_cell)))
    fgy = max(1, int(np.ceil(span[1] / f_cell)))
    fx, fy = np.meshgrid(
        lo[0] + (np.arange(fgx) + 0.5) * f_cell, lo[1] + (np.arange(fgy) + 0.5) * f_cell
    )
    centres = np.column_stack([fx.ravel(), fy.ravel()])
    chart_tree = cKDTree(uv)
    _, seed = chart_tree.query(centres)
    dist, near_idx = chart_tree.query(
        centres, k=AMBIGUITY_K, distance_upper_bound=AMBIGUITY_RADIUS * cell
    )
    found = np.isfinite(dist)
    near_idx = np.where(found, near_idx, 0)
    cos = np.einsum("fkc,fc->fk", normals[near_idx], normals[seed])
    spacing = np.sqrt(2 * np.pi / len(normals))
    ambiguous = np.any(found & (cos < np.cos(AMBIGUITY_SPACINGS * spacing)), axis=1)
    return f_cell, (fgy, fgx), seed, ambiguous


def _normal_grid_seeds(normals):
    """The nearest entry of each cell of the normals' (x, y) in [-1, 1]^2: ``(n_cells, seed)``."""
    spacing = np.sqrt(2 * np.pi / len(normals))
    n_cells = int(np.ceil(2.0 / (NORMAL_GRID_FRACTION * spacing)))
    gc = -1.0 + (np.arange(n_cells) + 0.5) * 2.0 / n_cells
    gxx, gyy = np.meshgrid(gc, gc)
    q = np.column_stack([gxx.ravel(), gyy.ravel(), np.zeros(gxx.size)])
    rr = np.hypot(q[:, 0], q[:, 1])
    q[:, :2] /= np.maximum(rr, 1.0)[:, None]
    q[:, 2] = np.sqrt(np.clip(1.0 - q[:, 0] ** 2 - q[:, 1] ** 2, 0.0, None))
    _, n_seed = cKDTree(normals).query(q)
    return n_cells, n_seed


@dataclass
class SignatureTable:
    """Table of normals and signatures of a fitted shading model, with its look-up.

    Build it with :meth:`from_model`; the look-up structures (chart, grid, per-entry
    Jacobians) are derived data, rebuilt from the model, never stored with a calibration
    (a cache may keep them: :meth:`lookup_state`).

    Attributes
    ----------
    coefficients : ndarray of shape (m, n_basis)
    degree : int
    normals : ndarray of shape (N, 3)
    signatures : ndarray of shape (N, m)
    norms : ndarray of shape (N,)
        ``||L(n)||`` of each entry.
    """

    coefficients: np.ndarray
    degree: int
    normals: np.ndarray
    signatures: np.ndarray
    norms: np.ndarray
    _aux: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_model(cls, coefficients, degree, table_size=10000, normals=None):
        """Tabulate the model on a Fibonacci hemisphere of ``table_size`` normals."""
        degree = _check_degree(degree)
        coefs = _check_coefficients(coefficients, degree)
        if normals is None:
            normals = fibonacci_hemisphere(table_size)
        else:
            normals = check_array("table normals", normals, ndim=2, finite=True).astype(float)
        t, norm, jt, jl, e1, e2 = _signature_jacobian(coefs, degree, normals)
        keep = norm > 1e-9 * max(float(norm.max()), 1e-300)
        if keep.sum() < 10:
            raise ValueError("the shading model is dark on almost the whole hemisphere")
        table = cls(coefs, degree, normals[keep], t[keep], norm[keep])
        table._aux.update(jt=jt[keep], jl=jl[keep], e1=e1[keep], e2=e2[keep])
        return table

    @property
    def n_lights(self) -> int:
        return self.signatures.shape[1]

    def _ensure_aux(self):
        if "jt" not in self._aux:
            t, norm, jt, jl, e1, e2 = _signature_jacobian(
                self.coefficients, self.degree, self.normals
            )
            self._aux.update(jt=jt, jl=jl, e1=e1, e2=e2)
        if "pinv" not in self._aux:
            jt = self._aux["jt"]
            jtj = np.einsum("pmi,pmj->pij", jt, jt)
            scale = np.trace(jtj, axis1=1, axis2=2)[:, None, None]
            jtj = jtj + 1e-9 * scale * np.eye(2) + 1e-300 * np.eye(2)
            pinv = np.linalg.solve(jtj, np.transpose(jt, (0, 2, 1)))  # (N, 2, m)
            gl = np.einsum("pm,pmj->pj", self.signatures, self._aux["jl"])  # d||L||
            spacing = np.sqrt(2 * np.pi / self.normals.shape[0])
            self._aux.update(pinv=pinv, gnorm=gl, max_step=3.0 * spacing)
        return self._aux

    def _ensure_grid(self):
        aux = self._ensure_aux()
        if "grid" in aux:
            return aux["grid"]
        t = self.signatures
        n = t.shape[0]
        chart, uv, lo, span, cell, (gy, gx), order, starts = _chart_cells(
            t, self._aux.get("cell_factor", 1.2)
        )
        e1, e2 = aux["e1"][order], aux["e2"][order]
        rank = np.empty(n, dtype=np.int64)
        rank[order] = np.arange(n)
        # neighbour graph on the hemisphere, in sorted positions
        n_nbr = min(N_NEIGHBOURS, n - 1)
        _, nb = cKDTree(self.normals).query(self.normals, k=n_nbr + 1)
        nbr = rank[nb[:, 1:]][order]
        f_cell, (fgy, fgx), seed, ambiguous = _fine_seeds(uv, lo, span, cell, self.normals)
        n_cells, n_seed = _normal_grid_seeds(self.normals)
        # d(L_i)/dn as a torque n x grad L_i: the change of L_i(R n) for a small rotation
        _, jac = shading_and_jacobian(self.coefficients, self.degree, self.normals)
        torque = np.cross(self.normals[:, None, :], jac)
        rec = self._entry_records(aux, order, e1, e2)
        grid = {
            "chart": chart,
            "origin": lo.astype(np.float64),
            "cell": cell,
            "shape": (gy, gx),
            "starts": starts,
            "order": order.astype(np.int64),
            "sig": np.ascontiguousarray(t[order]),
            "normals": np.ascontiguousarray(self.normals[order]),
            "e": np.ascontiguousarray(np.stack([e1, e2], axis=1)),  # (N, 2, 3)
            "pinv": np.ascontiguousarray(aux["pinv"][order]),
            "jt": np.ascontiguousarray(aux["jt"][order]),
            "norms": np.ascontiguousarray(self.norms[order]),
            "gnorm": np.ascontiguousarray(aux["gnorm"][order]),
            "nbr": np.ascontiguousarray(nbr, dtype=np.int64),
            "f_cell": float(f_cell),
            "f_shape": (fgy, fgx),
            "f_seed": np.ascontiguousarray(rank[seed], dtype=np.int64),
            "f_ambiguous": np.ascontiguousarray(ambiguous),
            "n_cells": n_cells,
            "n_seed": np.ascontiguousarray(rank[n_seed], dtype=np.int64),
            "torque": np.ascontiguousarray(torque[order]),
            # in the kernels' working precision: float64 here, a float32 copy for
            # float32 frames (see ``_working``)
            "rec": np.ascontiguousarray(rec, dtype=np.float64),
        }
        aux["grid"] = grid
        return grid

    def _entry_records(self, aux, order, e1, e2):
        """One record per entry (sorted order), read by the kernel's refinement.

        Fields in the order of reconstruct._ebps_kernel.RECORD_FIELDS (the order the
        far-light step reads them): signature (m), pinv (2 x m), normal (3), tangents
        (2 x 3), signature Jacobian (2 x m), ||L||, its gradient (2).
        """
        t = self.signatures
        n, m = t.shape
        so = order
        rec = np.concatenate(
            [
                t[so],
                aux["pinv"][so].reshape(n, 2 * m),
                self.normals[so],
                e1,
                e2,
                np.transpose(aux["jt"][so], (0, 2, 1)).reshape(n, 2 * m),
                self.norms[so, None],
                aux["gnorm"][so],
            ],
            axis=1,
        )
        if rec.shape[1] != record_offsets(m)["size"]:
            raise AssertionError("the record layout disagrees with the kernel's")
        return rec

    def lookup_state(self) -> dict:
        """The table and its look-up structures (built now if need be) as named arrays.

        Building the structures takes a few tenths of a second: an application that
        starts a process per walker keeps this in a cache, keyed by what the table is
        made from, and restores the table with :meth:`from_lookup_state`.

        Returns
        -------
        dict of str to ndarray
            ``table.*`` (the table), ``aux.*`` (per-entry derivatives), ``grid.*`` (the
            chart grid, seeds, neighbour graph and per-entry records).
        """
        grid = self._ensure_grid()
        state = {f"table.{k}": getattr(self, k) for k in _TABLE_ARRAYS}
        state["table.degree"] = np.array(self.degree)
        state.update({f"aux.{k}": self._aux[k] for k in _AUX_ARRAYS})
        state["aux.max_step"] = np.array(self._aux["max_step"])
        # the string keys only: (name, dtype) keys are working copies made on use
        state.update({f"grid.{k}": np.asarray(v) for k, v in grid.items() if isinstance(k, str)})
        return state

    @classmethod
    def from_lookup_state(cls, state: dict):
        """The table that :meth:`lookup_state` gave ``state``, look-up structures included.

        Its look-ups are those of the table the state was taken from, bit for bit (the
        arrays are the same). Raises ``ValueError`` when ``state`` lacks one of them.
        """
        want = [f"table.{k}" for k in (*_TABLE_ARRAYS, "degree")]
        want += [f"aux.{k}" for k in (*_AUX_ARRAYS, "max_step")]
        missing = [k for k in want if k not in state]
        if missing or not any(k.startswith("grid.") for k in state):
            raise ValueError(
                "state must hold a signature table's look-up state (SignatureTable."
                f"lookup_state); got one without {(missing or ['grid.*'])[0]!r}"
            )
        table = cls(
            degree=int(state["table.degree"]),
            **{k: np.asarray(state[f"table.{k}"]) for k in _TABLE_ARRAYS},
        )
        table._aux.update({k: np.asarray(state[f"aux.{k}"]) for k in _AUX_ARRAYS})
        table._aux["max_step"] = float(state["aux.max_step"])
        grid = {}
        for key, value in state.items():
            if not key.startswith("grid."):
                continue
            name = key[len("grid.") :]
            if name in _GRID_NUMBERS:
                grid[name] = _GRID_NUMBERS[name](value)
            elif name in _GRID_SHAPES:
                grid[name] = tuple(int(v) for v in value)
            else:
                grid[name] = np.asarray(value)
        table._aux["grid"] = grid
        return table

    def prepare(self, method="grid"):
        """Build the look-up structures now (otherwise done on the first look-up)."""
        check_option("method", method, LOOKUP_METHODS)
        if method != "brute":
            self._ensure_grid()
            get_kernel(self.n_lights)
        else:
            self._ensure_aux()
        return self

    def lookup(
        self,
        intensities,
        *,
        method: str = "grid",
        refine: str = "affine",
        implementation: str = "numba",
        n_iter: int = 10,
        max_ring=None,
    ):
        """Normals, albedo and residual of pixels from their intensities.

        Parameters
        ----------
        intensities : ndarray of shape (P, m)
            Intensities of ``P`` pixels under the ``m`` lights (all with ``||S|| > 0``).
        method : {"grid", "grid-exact", "brute"}
            Start of the refinement: the seeded chart grid (fast), the certified exact
            nearest entry by the chart grid, or the exact nearest by brute force.
        refine : {"affine", "gauss-newton", "none"}
            Refinement on the continuous model (see the module docstring).
        implementation : {"numba", "numpy"}
            ``"numba"`` runs the compiled grid kernel (``method="grid"`` only);
            ``"numpy"`` is the reference (brute-force search, numpy refinement).
        n_iter : int
            Iterations of ``refine="gauss-newton"``.
        max_ring : int, optional
            Stop the grid search after this many rings of cells around the query's cell
            even when the exactness bound is not yet met (the best entry found is then
            approximate). Only signatures far from the table's surface (noise, shadows,
            other materials) need many rings. ``None``: exact.

        Returns
        -------
        normals : ndarray of shape (P, 3)
        albedo : ndarray of shape (P,)
            ``||S|| / ||L(n)||``.
        residual : ndarray of shape (P,)
            ``||s - t(n)||``, the distance of the signature to the model's signature at
            the returned normal.
        index : ndarray of shape (P,)
            The nearest table entry.
        """
        check_option("method", method, LOOKUP_METHODS)
        check_option("refine", refine, REFINE_METHODS)
        check_option("implementation", implementation, IMPLEMENTATIONS)
        s_raw = check_array("intensities", intensities, ndim=2)
        if s_raw.shape[1] != self.n_lights:
            raise ValueError(
                f"intensities must have shape (P, {self.n_lights}) for a {self.n_lights}-light "
                f"table; got {s_raw.shape}"
            )
        if method != "brute" and implementation == "numpy":
            raise ValueError(
                "implementation='numpy' runs method='brute' (the reference); "
                "the grid search is compiled with numba"
            )
        if method == "brute" and implementation == "numba":
            implementation = "numpy"
        if method != "brute":
            # (P, m) -> (m, 1, P): a view, the kernel reads any strides
            frames = s_raw.T[:, None, :]
            if frames.dtype not in (np.float32, np.float64):
                frames = frames.astype(np.float64)
            p = s_raw.shape[0]
            out = self.run_kernel(
                frames,
                np.ones((1, p), dtype=bool),
                dark=-np.inf,
                min_lit=0,
                refine=refine,
                search="exact" if method == "grid-exact" else "seeded",
                max_ring=max_ring,
                want_index=True,
                out_dtype=np.float64,
            )
            out_n, out_a, out_r = out["normals"][0], out["albedo"][0], out["residual"][0]
            index = out["index"][0]
            if refine != "gauss-newton":
                return out_n, out_a, out_r, index
            start = self.normals[index]
        else:
            s64 = s_raw.astype(np.float64)
            index = self._brute_index(s64)
            if refine == "affine":
                return self._affine_numpy(s64, index) + (index,)
            start = self.normals[index]
            if refine == "none":
                norm = np.linalg.norm(s64, axis=1)
                t = self.signatures[index]
                res = np.linalg.norm(s64 / norm[:, None] - t, axis=1)
                return start.copy(), norm / self.norms[index], res, index
        n, a, r = self.refine_gauss_newton(s_raw, start, n_iter=n_iter)
        return n, a, r, index

    def run_kernel(
        self,
        frames,
        region,
        *,
        dark,
        min_lit,
        refine="affine",
        search="seeded",
        n_steps=1,
        max_ring=None,
        near=None,
        want_index=False,
        out_dtype=None,
    ):
        """Run the compiled pixel kernel on frames (see ``reconstruct._ebps_kernel``).

        Parameters
        ----------
        frames : ndarray of shape (m, H, W), float32 or float64
            Read in place (any strides).
        region : ndarray of shape (H, W) of bool
        dark : float
            A frame is lit at a pixel above this value.
        min_lit : int
            Pixels with fewer lit frames get no normal.
        refine : {"affine", "none"}
        search : {"seeded", "exact"}
            Start from the fine chart cell's precomputed entry (exact search only in
            ambiguous cells), or from the exact nearest entry everywhere.
        n_steps : int
            Affine steps of ``refine="affine"``.
        max_ring : int, optional
            Cap on the scan's half-width in coarse cells.
        near : dict, optional
            Near-light geometry: ``positions`` (m, 3), ``sphere_centre`` (3,),
            ``sphere_radius``, ``focal``, ``principal_point``, ``depth`` ((H, W) or (1, 1)),
            ``n_iter`` and optionally ``region`` ((H, W) bool: the pixels corrected; the
            others get the far-light look-up; default all).

        Returns
        -------
        dict with ``normals`` (H, W, 3), ``albedo``, ``residual`` (H, W), ``valid``
        (H, W) bool, ``n_lit`` (H, W) uint8 (int64 for 256 lights or more) and ``index`` (H, W) int64 (table entry, or
        -1; only with ``want_index``).
        """
        m, h, w = frames.shape
        kernel = get_kernel(m)
        out = self._kernel_outputs(frames, out_dtype, want_index)
        a = self._kernel_arguments(m, near, frames.dtype)
        depth = np.ones((1, 1)) if near is None else near["depth"]
        kernel(
            *self._leading_arguments(frames, region, dark, min_lit, a),
            int(n_steps) if refine == "affine" else 0,
            search == "exact",
            np.int64(-1 if max_ring is None else max_ring),
            near is not None,
            a["geometry"],
            depth,
            a["near_region"],
            a["near_cols"],
            a["n_iter"],
            *self._output_list(out, want_index),
        )
        if want_index:
            valid = out["index"] >= 0
            out["index"][valid] = self._ensure_grid()["order"][out["index"][valid]]
        return out

    def median_residuals(self, frames, region, depths, *, dark, min_lit, near, rounds=2):
        """Median near-light look-up residual over ``region`` at each constant depth.

        One compiled call (``reconstruct._ebps_kernel._scan_kernel``) for the whole scan
        of :func:`reconstruct.estimate_distance`; at each depth the look-up of
        :meth:`run_kernel` with ``n_iter=rounds``, each pixel read once.

        Parameters
        ----------
        frames : ndarray of shape (m, H, W), float32 or float64
        region : ndarray of shape (H, W) of bool
        depths : ndarray of shape (D,)
            Metres along the optical axis.
        dark, min_lit :
            As :meth:`run_kernel`.
        near : dict
            As :meth:`run_kernel`'s, without ``depth``, ``region`` and ``n_iter``.
        rounds : int
            Correction rounds of each look-up.

        Returns
        -------
        ndarray of shape (D,)
            The median of the finite residuals of ``region`` (inf where none).
        """
        m = frames.shape[0]
        a = self._kernel_arguments(m, near, frames.dtype)
        medians = np.empty(len(depths))
        get_scan_kernel(m)(
            *self._leading_arguments(frames, region, dark, min_lit, a),
            a["geometry"],
            np.ascontiguousarray(depths, dtype=np.float64),
            int(rounds),
            medians,
        )
        return medians

    @staticmethod
    def _kernel_outputs(frames, out_dtype, want_index):
        m, h, w = frames.shape
        dtype = frames.dtype if out_dtype is None else np.dtype(out_dtype)
        return {
            "normals": np.empty((h, w, 3), dtype=dtype),
            "albedo": np.empty((h, w), dtype=dtype),
            "residual": np.empty((h, w), dtype=dtype),
            "valid": np.empty((h, w), dtype=bool),
            # a byte per pixel: these outputs are written for every pixel of the frames
            "n_lit": np.empty((h, w), dtype=np.uint8 if m < 256 else np.int64),
            "index": np.empty((h, w) if want_index else (1, 1), dtype=np.int64),
        }

    @staticmethod
    def _output_list(out, want_index):
        names = ("normals", "albedo", "residual", "valid", "n_lit", "index")
        return (*(out[k] for k in names), bool(want_index))

    @staticmethod
    def _leading_arguments(frames, region, dark, min_lit, a):
        """The arguments both kernels start with (after the lights)."""
        dark = _threshold_below(float(dark), _working_dtype(frames.dtype))
        return (frames, region, dark, int(min_lit), a["table"], a["near_rec"], a["max_step"])

    def _kernel_arguments(self, m, near, frames_dtype):
        """The kernels' table tuple, near-light record and geometry for ``m`` lights.

        The per-entry records and the chart of the unit-signature stage are in the
        working precision of ``frames_dtype`` (see ``_working``).
        """
        g = self._ensure_grid()
        wt = _working_dtype(frames_dtype)
        if near is None:
            lpos, centre, radius = np.zeros((m, 3)), np.zeros(3), 0.0
            focal, ppx, ppy, n_iter = 1.0, 0.0, 0.0, 0
            near_region = np.ones((1, 1), dtype=bool)
        else:
            lpos = np.ascontiguousarray(near["positions"], dtype=np.float64)
            centre = np.ascontiguousarray(near["sphere_centre"], dtype=np.float64)
            radius = float(near["sphere_radius"])
            focal = float(near["focal"])
            ppx, ppy = (float(v) for v in near["principal_point"])
            n_iter = int(near.get("n_iter", 0))
            near_region = near.get("region")
            if near_region is None:
                near_region = np.ones((1, 1), dtype=bool)
            near_region = np.ascontiguousarray(near_region, dtype=bool)
        # in the order the kernels unpack them (reconstruct._ebps_kernel)
        table = (
            g["chart"],
            g["origin"],
            g["cell"],
            g["shape"][0],
            g["shape"][1],
            g["starts"],
            g["sig"],
            g["nbr"],
            g["f_cell"],
            g["f_shape"][0],
            g["f_shape"][1],
            g["f_seed"],
            g["f_ambiguous"],
            g["n_cells"],
            g["n_seed"],
            self._working("rec", wt),
            self._working("chart", wt),
        )
        return {
            "table": table,
            "near_rec": (
                self._near_record(lpos, centre, radius, wt)
                if near is not None
                else np.zeros((1, 5 * m), dtype=wt)
            ),
            "max_step": self._ensure_aux()["max_step"],
            "geometry": (lpos, centre, radius, focal, ppx, ppy),
            "near_region": near_region,
            "near_cols": _row_spans(near_region),
            "n_iter": n_iter,
        }

    def _working(self, name, dtype):
        """The grid's array ``name`` in the working precision ``dtype`` (copies cached)."""
        g = self._ensure_grid()
        key = (name, np.dtype(dtype).str)
        if key not in g:
            g[key] = np.ascontiguousarray(g[name], dtype=dtype)
        return g[key]

    def _near_record(self, positions, centre, radius, dtype=np.float64):
        """The kernel's per-entry near-light record (sorted entries, (N, 5 m)), cached.

        Computed in float64, returned in ``dtype`` (the kernel's working precision).

        Per light ``j``, columns ``5 j ..``: ``o x (n x grad L_j)`` with ``o`` the unit
        vector from the entry's point on the calibration sphere (``centre + radius *
        n``) toward the light (3), the inverse of their squared distance (1) and
        ``L_j(n)`` (1); see ``reconstruct._ebps_kernel._near_correct``.
        """
        key = (
            "near_record", positions.tobytes(), centre.tobytes(), float(radius),
            np.dtype(dtype).str,
        )  # fmt: skip
        if key not in self._aux:
            g = self._ensure_grid()
            q = centre + radius * g["normals"]  # (N, 3)
            to_light = positions[None, :, :] - q[:, None, :]  # (N, m, 3)
            d2 = np.sum(to_light**2, axis=2)
            unit = to_light / np.sqrt(d2)[..., None]
            shading = g["norms"][:, None] * g["sig"]  # L(n) = ||L|| t
            rec = np.concatenate(
                [np.cross(unit, g["torque"]), 1.0 / d2[..., None], shading[..., None]], axis=2
            )
            # one light geometry per booth: keep the last few only
            for old in [k for k in self._aux if k[0:1] == ("near_record",)][:-3]:
                del self._aux[old]
            self._aux[key] = np.ascontiguousarray(rec.reshape(q.shape[0], -1), dtype=dtype)
        return self._aux[key]

    def _torque(self):
        """``n x grad L_i(n)`` of every entry: (N, m, 3) (zero where L_i is clipped)."""
        if "torque" not in self._aux:
            _, jac = shading_and_jacobian(self.coefficients, self.degree, self.normals)
            self._aux["torque"] = np.cross(self.normals[:, None, :], jac)
        return self._aux["torque"]

    def _brute_index(self, s, chunk=8192):
        t = self.signatures
        index = np.empty(s.shape[0], dtype=np.int64)
        for i in range(0, s.shape[0], chunk):
            index[i : i + chunk] = np.argmax(s[i : i + chunk] @ t.T, axis=1)
        return index

    def _affine_numpy(self, s, index):
        aux = self._ensure_aux()
        norm = np.linalg.norm(s, axis=1)
        sn = s / norm[:, None]
        d = sn - self.signatures[index]
        delta = np.einsum("pjm,pm->pj", aux["pinv"][index], d)
        step = np.linalg.norm(delta, axis=1)
        shrink = np.minimum(1.0, aux["max_step"] / np.maximum(step, 1e-300))
        delta *= shrink[:, None]
        n = self.normals[index] + delta[:, :1] * aux["e1"][index] + delta[:, 1:] * aux["e2"][index]
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        lnorm = self.norms[index] + np.einsum("pj,pj->p", aux["gnorm"][index], delta)
        res = np.linalg.norm(d - np.einsum("pmj,pj->pm", aux["jt"][index], delta), axis=1)
        lnorm = np.where(lnorm > 0, lnorm, self.norms[index])
        return n, norm / lnorm, res

    def refine_gauss_newton(self, intensities, start, *, n_iter=10, chunk=16384):
        """Minimise ``||s - L(n)/||L(n)|| ||`` over unit normals by Gauss-Newton.

        Parameters
        ----------
        intensities : ndarray of shape (P, m)
        start : ndarray of shape (P, 3)
            Starting normals (e.g. the nearest table entries).

        Returns
        -------
        normals : ndarray of shape (P, 3)
        albedo : ndarray of shape (P,)
        residual : ndarray of shape (P,)
        """
        s = np.asarray(intensities, dtype=np.float64)
        n0 = check_array("start", start, shape=(s.shape[0], 3)).astype(np.float64)
        out_n = np.empty_like(n0)
        out_a = np.empty(s.shape[0])
        out_r = np.empty(s.shape[0])
        for i in range(0, s.shape[0], chunk):
            sl = slice(i, i + chunk)
            out_n[sl], out_a[sl], out_r[sl] = self._gn_chunk(s[sl], n0[sl].copy(), n_iter)
        return out_n, out_a, out_r

    def _gn_chunk(self, s, n, n_iter):
        norm = np.linalg.norm(s, axis=1)
        sn = s / np.where(norm > 0, norm, 1.0)[:, None]
        max_step = self._ensure_aux()["max_step"]
        t, lnorm, jt, _, e1, e2 = _signature_jacobian(self.coefficients, self.degree, n)
        cost = np.sum((sn - t) ** 2, axis=1)
        mu = np.full(s.shape[0], 1e-6)
        for _ in range(n_iter):
            r = sn - t
            jtj = np.einsum("pmi,pmj->pij", jt, jt)
            jtr = np.einsum("pmi,pm->pi", jt, r)
            diag = np.trace(jtj, axis1=1, axis2=2) + 1e-300
            a = jtj + (mu * diag)[:, None, None] * np.eye(2)
            delta = np.linalg.solve(a, jtr[:, :, None])[:, :, 0]
            step = np.linalg.norm(delta, axis=1)
            delta *= np.minimum(1.0, max_step / np.maximum(step, 1e-300))[:, None]
            cand = n + delta[:, :1] * e1 + delta[:, 1:] * e2
            cand /= np.linalg.norm(cand, axis=1, keepdims=True)
            ct, cl, cj, _, c1, c2 = _signature_jacobian(self.coefficients, self.degree, cand)
            ccost = np.sum((sn - ct) ** 2, axis=1)
            better = ccost <= cost
            n = np.where(better[:, None], cand, n)
            t = np.where(better[:, None], ct, t)
            lnorm = np.where(better, cl, lnorm)
            jt = np.where(better[:, None, None], cj, jt)
            e1 = np.where(better[:, None], c1, e1)
            e2 = np.where(better[:, None], c2, e2)
            cost = np.where(better, ccost, cost)
            mu = np.where(better, mu * 0.3, mu * 10.0)
        albedo = norm / np.where(lnorm > 0, lnorm, np.nan)
        return n, albedo, np.sqrt(cost)
