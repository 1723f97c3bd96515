"""Plots of biometric evaluations, written as PNG: CMC, DET (log axes), score histograms.

matplotlib is used through its object API with the Agg canvas created inside each
function (``Figure`` + ``FigureCanvasAgg``): no pyplot state, no backend switching at
import time, nothing shown on screen.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _figure(width=6.0, height=4.5):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part.png")
    fig.tight_layout()
    fig.savefig(tmp, format="png")
    tmp.replace(path)
    return path


def plot_cmc(curves: dict, path, *, title="Cumulative match characteristic") -> Path:
    """Write the CMC curves of several matchers to one PNG.

    Parameters
    ----------
    curves : dict of str to ndarray of shape (max_rank,)
        Identification rate at ranks 1..max_rank, per matcher.
    path : path-like
        Output PNG.
    """
    if not curves:
        raise ValueError("curves must hold at least one CMC curve")
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    lo = 1.0
    for name, rates in curves.items():
        r = np.asarray(rates, dtype=np.float64)
        ranks = np.arange(1, r.size + 1)
        ax.plot(ranks, r, marker="o", markersize=3, label=f"{name} (rank-1 {r[0]:.3f})")
        lo = min(lo, float(r.min()))
    ax.set_xlabel("rank")
    ax.set_ylabel("identification rate")
    ax.set_ylim(max(0.0, lo - 0.05), 1.005)
    ax.set_xlim(0.5, max(np.size(v) for v in curves.values()) + 0.5)
    ax.grid(True, alpha=0.3)
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    return _save(fig, path)


def plot_det(curves: dict, path, *, title="Detection error trade-off") -> Path:
    """Write DET curves (FNMR against FMR, both on log axes) to one PNG.

    Parameters
    ----------
    curves : dict of str to (fmr, fnmr)
        Per matcher, the arrays of :func:`recognition.det`. Zero rates cannot be drawn
        on log axes; they are drawn at the axis floor (half the smallest non-zero rate
        a sample of that size can show).
    path : path-like
    """
    if not curves:
        raise ValueError("curves must hold at least one DET curve")
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    floors = []
    for name, (fmr, fnmr) in curves.items():
        fmr = np.asarray(fmr, dtype=np.float64)
        fnmr = np.asarray(fnmr, dtype=np.float64)
        pos_fmr = fmr[fmr > 0]
        pos_fnmr = fnmr[fnmr > 0]
        floor = 0.5 * min(
            pos_fmr.min() if pos_fmr.size else 1.0, pos_fnmr.min() if pos_fnmr.size else 1.0
        )
        floors.append(floor)
        ax.step(
            np.maximum(fmr, floor), np.maximum(fnmr, floor), where="post", label=name, linewidth=1.2
        )
    floor = min(floors)
    ax.plot([floor, 1], [floor, 1], color="grey", linewidth=0.6, linestyle=":", label="FMR = FNMR")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(floor, 1.0)
    ax.set_ylim(floor, 1.0)
    ax.set_xlabel("false match rate (FMR)")
    ax.set_ylabel("false non-match rate (FNMR)")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def plot_score_histograms(
    mated, nonmated, path, *, threshold=None, title="Score distributions", bins=60
) -> Path:
    """Write the histograms of mated and non-mated scores (densities, log count axis).

    Parameters
    ----------
    mated : ndarray of shape (n_mated,)
    nonmated : ndarray of shape (n_nonmated,)
    path : path-like
    threshold : float, optional
        Drawn as a vertical line (e.g. the threshold at FMR 1e-3).
    """
    m = np.asarray(mated, dtype=np.float64)
    n = np.asarray(nonmated, dtype=np.float64)
    if m.size == 0 or n.size == 0:
        raise ValueError(
            f"need mated and non-mated scores; got {m.size} mated and {n.size} non-mated"
        )
    lo = float(min(m.min(), n.min()))
    hi = float(max(m.max(), n.max()))
    if hi <= lo:
        hi = lo + 1.0
    edges = np.linspace(lo, hi, int(bins) + 1)
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    ax.hist(n, bins=edges, density=True, alpha=0.55, label=f"non-mated ({n.size})")
    ax.hist(m, bins=edges, density=True, alpha=0.55, label=f"mated ({m.size})")
    if threshold is not None and np.isfinite(threshold):
        ax.axvline(float(threshold), color="k", linestyle="--", linewidth=1, label="threshold")
    ax.set_yscale("log")
    ax.set_xlabel("score (higher = more similar)")
    ax.set_ylabel("density")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return _save(fig, path)
