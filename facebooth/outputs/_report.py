"""Evaluation outputs: every score as CSV, the plots, and a short Markdown report.

:func:`write_identification_evaluation` is what ``facebooth eval identify`` calls once
it has score matrices: it computes the figures of every matcher
(:func:`recognition.evaluate_scores`), writes ``scores.csv``, ``cmc.png``, ``det.png``,
``scores_<matcher>.png`` and ``report.md`` into a folder, and returns the JSON summary.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from facebooth._command import _jsonable
from facebooth.outputs._plots import plot_cmc, plot_det, plot_score_histograms


def write_scores_csv(
    path, scores: dict, probe_ids, gallery_ids, *, probe_labels=None, gallery_labels=None
) -> Path:
    """Write every probe–gallery comparison, one row each, one score column per matcher.

    Parameters
    ----------
    path : path-like
    scores : dict of str to ndarray of shape (n_probes, n_gallery)
    probe_ids, gallery_ids : array_like of shape (n_probes,) and (n_gallery,)
        Subjects of the rows and columns.
    probe_labels, gallery_labels : array_like of str, optional
        Names of the captures (e.g. frame-set paths or session numbers).

    Columns: ``probe, probe_subject, gallery, gallery_subject, mated, <matcher>...``.
    """
    if not scores:
        raise ValueError("scores must hold at least one score matrix")
    p = np.asarray(probe_ids)
    g = np.asarray(gallery_ids)
    names = list(scores)
    mats = [np.asarray(scores[k], dtype=np.float64) for k in names]
    for k, s in zip(names, mats, strict=True):
        if s.shape != (p.size, g.size):
            raise ValueError(
                f"scores[{k!r}] must have shape ({p.size}, {g.size}) (probes, gallery); "
                f"got {s.shape}"
            )
    pl = np.arange(p.size) if probe_labels is None else np.asarray(probe_labels)
    gl = np.arange(g.size) if gallery_labels is None else np.asarray(gallery_labels)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["probe", "probe_subject", "gallery", "gallery_subject", "mated", *names])
        for i in range(p.size):
            for j in range(g.size):
                w.writerow(
                    [pl[i], p[i], gl[j], g[j], int(p[i] == g[j])] + [f"{s[i, j]:.7g}" for s in mats]
                )
    tmp.replace(path)
    return path


def _fmt(x, digits=4):
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "–"
    return f"{x:.{digits}f}"


def _figure_cell(res, value, ci_name):
    text = _fmt(value)
    ci = res.get("ci", {}).get(ci_name)
    if ci:
        text += f" [{ci[0]:.4f}, {ci[1]:.4f}]"
    return text


def _fta_lines(fta) -> list[str]:
    if fta is None:
        return []
    if isinstance(fta, dict):
        lines = [f"- FTA ({k}): {_fmt(v)}" for k, v in fta.items()]
    else:
        lines = [f"- FTA (frame sets that could not be reconstructed or aligned): {_fmt(fta)}"]
    return lines + [""]


def _results_table(results) -> list[str]:
    """One row per matcher: rank-1, rank-5, EER and the rates at each operating point."""
    first = next(iter(results.values()))
    fpirs = list(first.get("fnir_at_fpir", {}))
    fmrs = list(first.get("fnmr_at_fmr", {}))
    head = ["matcher", "rank-1", "rank-5", "EER"]
    head += [f"FNMR @ FMR {k}" for k in fmrs] + [f"FNIR @ FPIR {k}" for k in fpirs]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, res in results.items():
        row = [
            name,
            _figure_cell(res, res["rank1"], "rank1"),
            _figure_cell(res, res["rank5"], "rank5"),
            _figure_cell(res, res["eer"], "eer"),
        ]
        row += [_figure_cell(res, res["fnmr_at_fmr"][k], f"fnmr_at_fmr_{k}") for k in fmrs]
        row += [
            _figure_cell(res, res.get("fnir_at_fpir", {}).get(k), f"fnir_at_fpir_{k}")
            for k in fpirs
        ]
        lines.append("| " + " | ".join(row) + " |")
    return lines + [""]


def _results_lines(results) -> list[str]:
    if not results:
        return []
    first = next(iter(results.values()))
    lines = _results_table(results)
    lines += [
        f"Probes: {first['n_mated_probes']} mated, {first['n_nonmated_probes']} non-mated; "
        f"gallery: {first['n_gallery']} templates of {first['n_gallery_subjects']} subjects.",
        "",
    ]
    unresolved = [
        f"{name} {label} {k}"
        for label, key in (("FPIR", "fpir_operating_points"), ("FMR", "fmr_operating_points"))
        for name, res in results.items()
        for k, op in res.get(key, {}).items()
        if not op["resolved"]
    ]
    if unresolved:
        lines += [
            "Too few non-mated comparisons to measure: "
            + ", ".join(unresolved)
            + " (the threshold is then above every non-mated score).",
            "",
        ]
    return lines


def _figure_lines(figures, folder) -> list[str]:
    """Markdown image links, relative to ``folder`` when inside it."""
    if not figures:
        return []
    lines = ["## Figures", ""]
    for f in figures:
        f = Path(f)
        try:
            rel = f.relative_to(folder)
        except ValueError:
            rel = f
        lines += [f"![{f.stem}]({rel.as_posix()})", ""]
    return lines


def write_report(
    path, *, title, data, protocol, seed, results: dict, fta=None, figures=(), notes=()
) -> Path:
    """Write a short Markdown report of an identification/verification evaluation.

    Parameters
    ----------
    path : path-like
    title : str
    data : str or dict
        What was measured (manifest, synthetic population, face model...).
    protocol : str or dict
        Gallery/probe split, training population, matcher settings.
    seed : int or None
        The seed that makes the run reproducible.
    results : dict of str to dict
        Per matcher, the output of :func:`recognition.evaluate_scores`.
    fta : float or dict, optional
        Failure-to-acquire rate(s), reported apart from the matching errors.
    figures : sequence of path-like
        PNGs to link (relative to the report's folder when inside it).
    notes : sequence of str
        Extra lines (e.g. targets and whether they were met).
    """
    path = Path(path)
    lines = [f"# {title}", ""]
    lines += ["## Data", "", *_describe(data), "", "## Protocol", "", *_describe(protocol)]
    lines += ["", f"Seed: `{seed}`.", ""]
    lines += [
        "Metric names follow ISO/IEC 19795-1 (FMR, FNMR, FTA) and NIST FRTE (FNIR, FPIR). "
        "Scores are similarities (higher = more alike); ties count against the system. "
        "Intervals in brackets are percentile-bootstrap intervals over probe subjects.",
        "",
        "## Results",
        "",
    ]
    lines += _fta_lines(fta) + _results_lines(results)
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    lines += _figure_lines(figures, path.parent)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def _describe(item):
    if isinstance(item, dict):
        return [
            f"- {k}: {json.dumps(_jsonable(v)) if not isinstance(v, str) else v}"
            for k, v in item.items()
        ]
    return [str(item)]


def _best(results):
    """The matcher with the highest rank-1 rate, then the lowest EER."""
    return min(results, key=lambda k: (-results[k]["rank1"], results[k]["eer"]))


def _plots(out, scores, results, probe_ids, gallery_ids, fmr, files) -> list:
    """CMC, DET and per-matcher score histograms into ``out``; added to ``files``.

    Returns the figures in the order the report links them.
    """
    from recognition import det, pair_scores

    files["cmc_png"] = plot_cmc({k: r["cmc"] for k, r in results.items()}, out / "cmc.png")
    dets, figs = {}, [files["cmc_png"]]
    for name, s in scores.items():
        m, n = pair_scores(s, probe_ids, gallery_ids)
        fm, fn, _ = det(m, n)
        dets[name] = (fm, fn)
        thr = results[name]["fmr_operating_points"][repr(float(min(fmr)))]["threshold"]
        files[f"hist_{name}_png"] = plot_score_histograms(
            m,
            n,
            out / f"scores_{name}.png",
            threshold=thr,
            title=f"Score distributions: {name} (threshold at FMR {min(fmr):g})",
        )
    files["det_png"] = plot_det(dets, out / "det.png")
    figs += [files["det_png"]] + [v for k, v in files.items() if k.startswith("hist_")]
    return figs


def write_identification_evaluation(
    out_dir,
    scores: dict,
    probe_ids,
    gallery_ids,
    *,
    data,
    protocol,
    seed,
    fta=None,
    n_boot=200,
    probe_labels=None,
    gallery_labels=None,
    max_rank=20,
    fpir=(0.1, 0.01, 0.003),
    fmr=(1e-2, 1e-3),
    notes=(),
) -> dict:
    """Compute, plot and report the evaluation of several matchers on one split.

    Parameters
    ----------
    out_dir : path-like
        Folder for ``scores.csv``, ``cmc.png``, ``det.png``, ``scores_<matcher>.png``,
        ``report.md`` and ``summary.json``.
    scores : dict of str to ndarray of shape (n_probes, n_gallery)
        Similarity matrices per matcher (same probes and gallery).
    probe_ids, gallery_ids : array_like
        Subjects of the rows and columns; probes whose subject is not in the gallery
        are the non-mated searches.
    data, protocol, seed
        Stated in the report (see :func:`write_report`).
    fta : float, optional
        Failure-to-acquire rate of the probe and gallery captures.
    n_boot : int
        Bootstrap replicates of the confidence intervals (0: none).

    Returns
    -------
    dict
        JSON-able: the best matcher's ``rank1``, ``rank5``, ``eer``, ``fnmr_at_fmr``,
        ``fnir_at_fpir`` at the top level, ``best_matcher``, ``fta``, ``matchers`` (the
        full figures per matcher) and ``files``.
    """
    from recognition import evaluate_scores

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {
        name: evaluate_scores(
            s,
            probe_ids,
            gallery_ids,
            max_rank=max_rank,
            fpir=fpir,
            fmr=fmr,
            n_boot=n_boot,
            seed=seed if seed is not None else 0,
        )
        for name, s in scores.items()
    }
    files = {
        "scores_csv": write_scores_csv(
            out / "scores.csv",
            scores,
            probe_ids,
            gallery_ids,
            probe_labels=probe_labels,
            gallery_labels=gallery_labels,
        )
    }
    figs = _plots(out, scores, results, probe_ids, gallery_ids, fmr, files)
    files["report_md"] = write_report(
        out / "report.md",
        title="Identification and verification evaluation",
        data=data,
        protocol=protocol,
        seed=seed,
        results=results,
        fta=fta,
        figures=figs,
        notes=notes,
    )
    best = _best(results)
    b = results[best]
    summary = {
        "best_matcher": best,
        "rank1": b["rank1"],
        "rank5": b["rank5"],
        "eer": b["eer"],
        "fnmr_at_fmr": b["fnmr_at_fmr"],
        "fnir_at_fpir": b.get("fnir_at_fpir", {}),
        "fta": fta,
        "matchers": results,
        "files": {k: str(v) for k, v in files.items()},
    }
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    return summary
