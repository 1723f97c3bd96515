"""The demo: the booth's main job end to end on the synthetic booth, under one folder.

1. The synthetic booth writes frame sets with ground truth: the reference sphere, the
   people to enrol (session 0), their later passes (session 1) and walkers who were
   never enrolled.
2. The rig is calibrated from the sphere; the calibration goes into a fresh gallery.
3. No site training: the gallery identifies with the model shipped with facebooth (its
   descriptor, matcher and threshold for a false-match rate of 1e-3), as a new
   installation does on its first day.
4. The people are enrolled (one transaction each).
5. Every later walker is identified; the events are stored. Each decision's margin (its
   best score's distance from the threshold) is reported.
6. A grey photo of one enrolled person under a random lamp is identified by the cone
   templates stored at enrolment (``identify-image``).
Outputs: the reconstruction files of one walker, an identification summary PNG, the
gallery (SQLite) and a table on stdout.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from capture import DEFAULT_RIG_NAME, load_frameset, load_rig, read_manifest
from facebooth.booth._booth import Booth
from facebooth.booth._calibrate import calibrate_rig
from facebooth.booth._synthesis import write_synthetic_booth
from facebooth.booth._walker import CaptureRejected

BOOTH_ID = "demo-booth"


def run_demo(out: Path, *, subjects: int = 6, seed: int = 0) -> dict:
    """Run the demo under ``out``; its summary (JSON-able) and its text table.

    Returns
    -------
    dict
        ``summary``: the walkers' decisions, the photo's identification and the files
        written; ``text``: the same as a table for a terminal.
    """
    out = Path(out)
    db_url, entries, models = build_demo_gallery(out, subjects=subjects, seed=seed)
    with Booth(db_url, booth_id=BOOTH_ID) as booth:
        rows, example = _identify_walkers(booth, [e for e in entries if e.session != "0"])
        photo = _lamp_photo(booth, out, seed)
    files = _write_figures(out, rows, example, models.threshold)
    table = [{k: v for k, v in r.items() if k != "normals"} for r in rows]
    margins = [abs(r["margin"]) for r in rows if "margin" in r]
    payload = {
        "subjects": subjects,
        "seed": seed,
        "model": {
            "source": models.source,
            "template_version": models.template_version,
            "target_fmr": models.target_fmr,
            "smallest_supported_fmr": (
                None if models.support is None else models.support.smallest_supported_fmr
            ),
        },
        "walkers": table,
        "correct": sum(r.get("correct", False) for r in rows),
        "threshold": models.threshold,
        "smallest_margin": min(margins) if margins else None,
        "photo": photo,
        "files": {k: str(v) for k, v in files.items() if k != "report"},
    }
    head = (
        f"synthetic booth (seed {seed}): {subjects} people enrolled, {len(rows)} walkers "
        f"identified (2 never enrolled); no site training: the {models.source} model "
        f"{models.template_version}"
    )
    return {"summary": payload, "text": _summary_text(head, payload, example, files)}


def build_demo_gallery(out: Path, *, subjects: int = 6, seed: int = 0):
    """Steps 1-4 of the demo under ``out``: frame sets, calibration, enrolment (no training).

    Returns
    -------
    db_url : str
        The gallery (``out / "gallery.sqlite"``).
    entries : list of ManifestEntry
        The booth's frame sets: session ``"0"`` enrolled, ``"1"`` later passes of the same
        people, ``"stranger"`` people never enrolled.
    models : BoothModels
        The models the booth identifies with (the shipped ones).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    booth_data = _write_booth_data(out, subjects, seed)
    db_url = _calibrated_gallery(out / "gallery.sqlite", booth_data["calibration"])
    entries = read_manifest(booth_data["manifest"])
    with Booth(db_url, booth_id=BOOTH_ID) as booth:
        models = booth.models
        for e in entries:
            if e.session == "0":
                booth.enrol(e.subject, [e.path], sessions=["0"])
    return db_url, entries, models


def _write_booth_data(out: Path, subjects: int, seed: int):
    """The synthetic booth's frame sets of the booth's people (0..subjects-1 are enrolled,
    the next two never are)."""
    return write_synthetic_booth(
        out / "booth", subjects=subjects, sessions=2, seed=seed, strangers=2, overwrite=True
    )


def _calibrated_gallery(db_path: Path, sphere_frameset) -> str:
    """A fresh gallery at ``db_path`` holding the rig's calibration from the sphere; its URL."""
    for leftover in (
        db_path,
        Path(f"{db_path}-wal"),
        Path(f"{db_path}-shm"),
        db_path.parent / "gallery.sqlite_files",
    ):
        if leftover.is_dir():
            shutil.rmtree(leftover)
        elif leftover.exists():
            leftover.unlink()
    db_url = f"sqlite:///{db_path}"
    rig = load_rig(DEFAULT_RIG_NAME)
    calibration, _outline, _ = calibrate_rig(load_frameset(sphere_frameset), rig)
    with Booth(db_url, rig=rig, need_models=False, create=True) as booth:
        booth.store_calibration(calibration)
    return db_url


def _identify_walkers(booth: Booth, entries):
    """Identify every later walker; the table's rows and the first walker's capture."""
    rows, example = [], None
    for e in entries:
        try:
            capture = booth.reconstruct(e.path)
        except CaptureRejected as exc:
            rows.append({"walker": e.path.parent.name, "truth": e.subject, "refused": str(exc)})
            continue
        result = booth.search(capture, top_k=3)
        enrolled = e.session != "stranger"
        best = result.candidates[0]
        correct = (
            (result.decision == "known" and best.subject == e.subject)
            if enrolled
            else result.decision == "unknown"
        )
        rows.append(
            {
                "walker": f"{e.subject}/{e.session}",
                "truth": e.subject if enrolled else f"{e.subject} (never enrolled)",
                "decision": result.decision,
                "best": best.subject,
                "score": best.score,
                "margin": result.margin,
                "estimated_fmr": None if result.estimated_fmr is None else result.estimated_fmr[0],
                "correct": bool(correct),
                "normals": capture.reconstruction.normals,
            }
        )
        if example is None:
            example = (e, capture)
    return rows, example


def _write_figures(out: Path, rows, example, threshold) -> dict:
    """One walker's reconstruction files, its frames and the identification summary."""
    from facebooth.booth._pipeline import write_reconstruction
    from facebooth.outputs._images import write_png
    from facebooth.outputs._overview import frames_overview

    _e, capture = example
    frameset = capture.frameset
    report = write_reconstruction(
        capture.reconstruction,
        capture.details,
        out / "reconstruction",
        light_ids=frameset.light_ids,
    )
    overview = write_png(
        out / "walker_overview.png",
        frames_overview(frameset.frames - frameset.dark, None, labels=frameset.light_ids),
    )
    summary_png = _summary_png(rows, threshold, out / "identification_summary.png")
    return {
        "reconstruction": out / "reconstruction",
        "identification_summary_png": summary_png,
        "walker_overview_png": overview,
        "gallery": out / "gallery.sqlite",
        "report": report,
    }


def _summary_text(head: str, payload: dict, example, files: dict) -> str:
    """The demo's table for a terminal."""
    e, capture = example
    photo = payload["photo"]
    lines = [
        head,
        f"  {'walker':<18} {'truth':<28} {'decision':<8} {'best':<7} {'score':>7} {'margin':>7} {'est. FMR':>9}",
    ]
    floor = payload["model"]["smallest_supported_fmr"] or 0.0
    for r in payload["walkers"]:
        if "refused" in r:
            lines.append(f"  {r['walker']:<18} refused: {r['refused']}")
            continue
        mark = "ok" if r["correct"] else "WRONG"
        fmr = "" if r["estimated_fmr"] is None else f"{r['estimated_fmr']:.1e}"
        if r["estimated_fmr"] is not None and r["estimated_fmr"] <= floor:
            fmr = f"<={fmr}"  # at the floor the comparisons support: a bound, not a figure
        lines.append(
            f"  {r['walker']:<18} {r['truth']:<28} {r['decision']:<8} {r['best']:<7} "
            f"{r['score']:7.3f} {r['margin']:+7.3f} {fmr:>9}  {mark}"
        )
    timings = files["report"].get("timings_s", capture.reconstruction.timings)
    lines += [
        f"  {payload['correct']}/{len(payload['walkers'])} walkers handled correctly "
        f"(threshold {payload['threshold']:.3f} for FMR {payload['model']['target_fmr']:g}; "
        f"smallest margin {payload['smallest_margin']:.3f})",
        f"reconstruction of {e.subject}/{e.session}: {files['reconstruction']} (stages "
        + ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in timings.items())
        + ")",
        f"photo of {photo['truth']} (a later session) under a lamp the booth never used "
        f"({photo['lamp_angle_deg']:.0f} deg off axis), identify-image: {photo['decision']}, "
        f"best {photo['best']} (cone distance {photo['distance']:.3f}) "
        f"{'ok' if photo['best'] == photo['truth'] else 'WRONG'}: {photo['png']}",
        f"identification summary: {files['identification_summary_png']}",
        f"walker frames: {files['walker_overview_png']}",
        f"gallery: {files['gallery']}",
    ]
    return "\n".join(lines)


def _lamp_photo(booth: Booth, out: Path, seed: int) -> dict:
    """One grey photo of enrolled person 0 under a random lamp, identified by its cones."""
    from capture import SyntheticBooth
    from capture._synth_photo import render_photo
    from facebooth.outputs._images import write_png
    from recognition import random_light_directions

    synthetic = SyntheticBooth(seed=seed)
    light = random_light_directions(1, seed=seed + 11, max_angle=60.0)[0]
    image, _ = render_photo(synthetic, 0, 1, light, seed=seed)
    png = write_png(out / "photo_lamp.png", np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16))
    result = booth.identify_image(image, top_k=3)
    best = result.candidates[0]
    return {
        "truth": "s0000",
        "lamp_angle_deg": float(np.degrees(np.arccos(light[2]))),
        "decision": result.decision,
        "best": best.subject,
        "distance": best.distance,
        "png": str(png),
    }


def _summary_png(rows, threshold, path) -> Path:
    """A tile per identified walker: its normal map, the decision and the best candidate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from facebooth.outputs._images import normals_to_rgb

    shown = [r for r in rows if "normals" in r]
    cols = min(4, max(1, len(shown)))
    nrows = -(-len(shown) // cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(3.0 * cols, 3.3 * nrows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, r in zip(axes.ravel(), shown, strict=False):
        ax.imshow(normals_to_rgb(r["normals"]))  # pixels without a normal are black
        colour = "green" if r["correct"] else "red"
        ax.set_title(
            f"{r['walker']}\n{r['decision']}: {r['best']} ({r['score']:.2f})",
            color=colour,
            fontsize=9,
        )
    fig.suptitle(f"facebooth demo: identification at threshold {threshold:.3f}")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
