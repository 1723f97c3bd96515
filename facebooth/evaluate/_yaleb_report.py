"""The report of ``facebooth eval yaleb --out``: results.json, report.md, the worst probes' PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from facebooth._command import to_json
from facebooth.evaluate._yaleb_protocol import TEST_SUBSETS


def table_md(result) -> str:
    """The error rates (%) of every method on subsets 2-5 as a Markdown table."""
    rows = ["| method | " + " | ".join(f"subset {s}" for s in TEST_SUBSETS) + " |"]
    rows.append("|---" * (len(TEST_SUBSETS) + 1) + "|")
    for name in result["error_rate"]:
        er = result["error_rate"][name]
        rows.append(
            f"| {name} | " + " | ".join(f"{100 * er[str(s)]:.1f}%" for s in TEST_SUBSETS) + " |"
        )
    return "\n".join(rows)


def _sources_md(result) -> list[str]:
    src = result["error_sources"]
    top = ", ".join(f"{k} {v}" for k, v in list(src["by_subject"].items())[:6])
    lights = ", ".join(f"{k} {v}" for k, v in list(src["by_light"].items())[:6])
    return [
        "## Where the cones_cast errors come from",
        "",
        f"{src['errors']} misclassified probes, {src['bad_frames']} of them frames flagged "
        "`.pgm.bad` (kept in the test sets, as in the literature).",
        f"By subject: {top or 'none'}.",
        f"By light: {lights or 'none'}.",
        "",
    ]


def _worst_md(result, worst) -> list[str]:
    md = [
        "## Worst probes of cones_cast",
        "",
        "Each row of `worst_cones_cast.png`: the probe, its nearest image in its own cone, its "
        "nearest image in the cone it was assigned to.",
        f"Probe alignment: {result['config']['probe_alignment']}; the images show the "
        "untranslated probe and its fits, the distances are those ranked.",
        "",
        "| probe | subset | subject | predicted | .bad | d(own) | d(predicted) |",
        "|---|---|---|---|---|---|---|",
    ]
    for f in worst:
        md.append(
            f"| {f['probe']} | {f['subset']} | {f['subject']} | {f['predicted']} | "
            f"{'yes' if f['bad_frame'] else ''} | {f['distance_own']:.3f} | "
            f"{f['distance_predicted']:.3f} |"
        )
    return md


def _worst_tiles(worst, extras, fit_kw):
    """Per worst probe: the probe, its fit in its own cone, its fit in the predicted cone."""
    from facebooth.outputs._images import scalar_to_gray
    from recognition import cone_projection

    cast, test, preds, _ = extras
    index = {name: i for i, name in enumerate(test.names)}
    tiles = []
    for f in worst:
        i = index[f["probe"]]
        img = test.images[i]
        own, _, _ = cone_projection(cast[test.labels[i]], img, **fit_kw)
        other, _, _ = cone_projection(cast[preds["cones_cast"][i]], img, **fit_kw)
        hi = max(float(np.nanmax(img)), 1e-6)
        tiles.append(np.hstack([scalar_to_gray(a, lo=0, hi=hi) for a in (img, own, other)]))
    return tiles


def write_yaleb_report(out: Path, result, extras, n_worst, fit_kw) -> None:
    """Write ``results.json``, ``report.md`` and ``worst_cones_cast.png`` into ``out``.

    ``extras`` and ``fit_kw`` are :func:`facebooth.evaluate._yaleb_protocol.evaluate`'s
    second result and :meth:`YaleBProtocol.fit_options` (to redo the worst probes' fits).
    """
    from facebooth.outputs._images import write_png

    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(to_json(result) + "\n")
    worst = result["failures"]["cones_cast"][:n_worst]
    md = ["# Yale B protocol (trained on subset 1)", "", table_md(result), ""]
    md += _sources_md(result) + _worst_md(result, worst)
    tiles = _worst_tiles(worst, extras, fit_kw)
    if tiles:
        write_png(out / "worst_cones_cast.png", np.vstack(tiles))
    (out / "report.md").write_text("\n".join(md) + "\n")
