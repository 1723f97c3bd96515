"""Plots, score CSV and the Markdown report of an identification evaluation."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from facebooth.outputs._plots import plot_cmc, plot_det, plot_score_histograms
from facebooth.outputs._report import write_identification_evaluation, write_scores_csv
from recognition import cmc, det, pair_scores


def _scores(seed=0, n_sub=25, separation=3.0):
    rng = np.random.default_rng(seed)
    gallery = np.arange(n_sub)
    probes = np.r_[np.repeat(gallery, 2), np.arange(100, 110)]
    s = rng.normal(size=(probes.size, n_sub))
    mated = probes < 100
    s[np.flatnonzero(mated), probes[mated]] += separation
    return s, probes, gallery


def _is_png(path):
    data = path.read_bytes()
    return len(data) > 1000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_plots_write_pngs(tmp_path):
    s, p, g = _scores()
    m, n = pair_scores(s, p, g)
    fmr, fnmr, _ = det(m, n)
    assert _is_png(
        plot_cmc({"a": cmc(s, p, g, 10), "b": cmc(s * 0.5, p, g, 10)}, tmp_path / "c.png")
    )
    assert _is_png(plot_det({"a": (fmr, fnmr)}, tmp_path / "sub" / "d.png"))
    assert _is_png(plot_score_histograms(m, n, tmp_path / "h.png", threshold=1.0))
    assert not list(tmp_path.glob("*.part.png"))
    with pytest.raises(ValueError, match="need mated and non-mated scores"):
        plot_score_histograms([], n, tmp_path / "x.png")
    with pytest.raises(ValueError, match="curves must hold at least one"):
        plot_cmc({}, tmp_path / "x.png")


def test_scores_csv_has_every_comparison(tmp_path):
    s, p, g = _scores()
    path = write_scores_csv(tmp_path / "s.csv", {"m1": s, "m2": -s}, p, g)
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == s.size
    r = rows[5 * g.size + 7]
    assert int(r["probe"]) == 5 and int(r["gallery"]) == 7
    assert float(r["m1"]) == pytest.approx(s[5, 7], rel=1e-6)
    assert float(r["m2"]) == pytest.approx(-s[5, 7], rel=1e-6)
    assert sum(int(r["mated"]) for r in rows) == 50
    with pytest.raises(ValueError, match=r"scores\['m1'\] must have shape"):
        write_scores_csv(tmp_path / "t.csv", {"m1": s[:3]}, p, g)


def test_evaluation_outputs_and_report(tmp_path):
    s, p, g = _scores()
    weak = _scores(seed=1, separation=1.0)[0]
    summary = write_identification_evaluation(
        tmp_path / "eval",
        {"strong": s, "weak": weak},
        p,
        g,
        data={"population": "25 test subjects", "face_model": "procedural"},
        protocol="session 0 enrolled, sessions 1-2 probed; 10 non-mated walkers",
        seed=1234,
        fta=0.02,
        n_boot=50,
    )
    out = tmp_path / "eval"
    for name in ("cmc.png", "det.png", "scores_strong.png", "scores_weak.png"):
        assert _is_png(out / name)
    assert summary["best_matcher"] == "strong"
    assert summary["rank1"] == cmc(s, p, g, 1)[0]
    assert set(summary["matchers"]) == {"strong", "weak"}
    assert json.loads((out / "summary.json").read_text())["best_matcher"] == "strong"
    report = (out / "report.md").read_text()
    for needed in (
        "## Data",
        "## Protocol",
        "1234",
        "25 test subjects",
        "FTA",
        "0.0200",
        "FNIR @ FPIR 0.003",
        "FNMR @ FMR 0.001",
        "![cmc](cmc.png)",
        "| strong |",
    ):
        assert needed in report, needed
    # the report's rank-1 figure is the computed one, with its bootstrap interval
    lo, hi = summary["matchers"]["strong"]["ci"]["rank1"]
    assert f"{summary['rank1']:.4f} [{lo:.4f}, {hi:.4f}]" in report
