"""The demo: the booth's main job end to end on the synthetic booth, under one folder.

1. The synthetic booth writes frame sets with ground truth: the reference sphere, a
   training population, the people to enrol (session 0), their later passes (session 1)
   and walkers who were never enrolled.
2. The rig is calibrated from the sphere; the calibration goes into a fresh gallery.
3. The descriptor, matcher and threshold are trained on the training population.
4. The people are enrolled (one transaction each).
5. Every later walker is identified; the events are stored.
6. A grey photo of one enrolled person under a random lamp is identified by the cone
   templates stored at enrolment (``identify-image``).
Outputs: the reconstruction files of one walker, an identification summary PNG, the
gallery (SQLite) and a table on stdout.
"""

from __future__ import annotations

import shutil
from argparse import Namespace
from pathlib import Path

import numpy as np

from capture import DEFAULT_RIG_NAME, load_frameset, load_rig, read_manifest
from facebooth.booth._synthesis import write_synthetic_booth


def run_demo(out: Path, *, subjects: int = 6, train_people: int = 10, seed: int = 0) -> dict:
    from facebooth.booth import _services as _booth
    from facebooth.booth._calibrate import calibrate_rig
    from facebooth.booth._pipeline import write_reconstruction
    from facebooth.booth._walker import CaptureRejected
    from facebooth.cli._context import BoothContext
    from facebooth.cli.enroll import _enrol_one
    from facebooth.outputs._images import write_png
    from facebooth.outputs._overview import frames_overview
    from gallery_db import Gallery

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "booth"
    # People 0..subjects-1 are enrolled, the next two never are; the training population
    # is other people again (ids from 1000).
    summary = write_synthetic_booth(
        data, subjects=subjects, sessions=2, seed=seed, strangers=2, overwrite=True
    )
    train_summary = write_synthetic_booth(
        out / "training",
        subjects=train_people,
        sessions=2,
        seed=seed,
        first_subject=1000,
        overwrite=True,
    )
    db_path = out / "gallery.sqlite"
    for leftover in (
        db_path,
        Path(f"{db_path}-wal"),
        Path(f"{db_path}-shm"),
        out / "gallery.sqlite_files",
    ):
        if leftover.is_dir():
            shutil.rmtree(leftover)
        elif leftover.exists():
            leftover.unlink()
    rig = load_rig(DEFAULT_RIG_NAME)
    calibration, _outline, _ = calibrate_rig(load_frameset(summary["calibration"]), rig)
    with Gallery(f"sqlite:///{db_path}", create=True) as gallery:
        _booth.store_calibration(gallery, calibration)
    args = Namespace(db=f"sqlite:///{db_path}", rig=DEFAULT_RIG_NAME, booth_id="demo-booth")

    with BoothContext(args, need_models=False) as ctx:
        faces, labels = [], []
        for e in read_manifest(train_summary["manifest"]):
            _fs, recon, _d, _v = ctx.reconstruct(e.path)
            faces.append(_booth.align(recon))
            labels.append(e.subject)
        models = _booth.store_models(ctx.gallery, _booth.train_models(faces, labels, seed=seed))

    entries = read_manifest(summary["manifest"])
    rows = []
    with BoothContext(args) as ctx:
        for e in entries:
            if e.session == "0":
                _enrol_one(ctx, e.subject, [e.path], sessions=["0"])
        example = None
        for e in entries:
            if e.session == "0":
                continue
            try:
                frameset, recon, details, vector = ctx.reconstruct(e.path)
            except CaptureRejected as exc:
                rows.append({"walker": e.path.parent.name, "truth": e.subject, "refused": str(exc)})
                continue
            result = _booth.identify(
                ctx.gallery, frameset, vector, models, top_k=3, booth_id="demo-booth"
            )
            enrolled = e.session != "stranger"
            best, score = result.candidates[0]
            correct = (
                (result.decision == "known" and best == e.subject)
                if enrolled
                else result.decision == "unknown"
            )
            rows.append(
                {
                    "walker": f"{e.subject}/{e.session}",
                    "truth": e.subject if enrolled else f"{e.subject} (never enrolled)",
                    "decision": result.decision,
                    "best": best,
                    "score": score,
                    "correct": bool(correct),
                    "normals": recon.normals,
                }
            )
            if example is None:
                example = (e, frameset, recon, details)
        photo = _lamp_photo(ctx.gallery, out, seed)
    e, frameset, recon, details = example
    report = write_reconstruction(
        recon, details, out / "reconstruction", light_ids=frameset.light_ids
    )
    overview = write_png(
        out / "walker_overview.png",
        frames_overview(frameset.frames - frameset.dark, None, labels=frameset.light_ids),
    )
    summary_png = _summary_png(rows, models.threshold, out / "identification_summary.png")
    table = [{k: v for k, v in r.items() if k != "normals"} for r in rows]
    n_ok = sum(r.get("correct", False) for r in rows)
    lines = [
        f"synthetic booth (seed {seed}): {subjects} people enrolled, {len(rows)} walkers identified "
        f"(2 never enrolled); training population {train_people} other people",
        f"  {'walker':<18} {'truth':<28} {'decision':<8} {'best':<7} {'score':>7}",
    ]
    for r in table:
        if "refused" in r:
            lines.append(f"  {r['walker']:<18} refused: {r['refused']}")
            continue
        mark = "ok" if r["correct"] else "WRONG"
        lines.append(
            f"  {r['walker']:<18} {r['truth']:<28} {r['decision']:<8} {r['best']:<7} {r['score']:7.3f}  {mark}"
        )
    lines += [
        f"  {n_ok}/{len(rows)} walkers handled correctly (threshold {models.threshold:.3f})",
        f"reconstruction of {e.subject}/{e.session}: {out / 'reconstruction'} (stages "
        + ", ".join(
            f"{k} {v * 1000:.0f} ms" for k, v in report.get("timings_s", recon.timings).items()
        )
        + ")",
        f"photo of {photo['truth']} (a later session) under a lamp the booth never used "
        f"({photo['lamp_angle_deg']:.0f} deg off axis), identify-image: {photo['decision']}, "
        f"best {photo['best']} (cone distance {photo['distance']:.3f}) "
        f"{'ok' if photo['best'] == photo['truth'] else 'WRONG'}: {photo['png']}",
        f"identification summary: {summary_png}",
        f"walker frames: {overview}",
        f"gallery: {db_path}",
    ]
    payload = {
        "subjects": subjects,
        "train_people": train_people,
        "seed": seed,
        "walkers": table,
        "correct": n_ok,
        "threshold": models.threshold,
        "photo": photo,
        "files": {
            "reconstruction": str(out / "reconstruction"),
            "identification_summary_png": str(summary_png),
            "walker_overview_png": str(overview),
            "gallery": str(db_path),
        },
    }
    return {"summary": payload, "text": "\n".join(lines)}


def _lamp_photo(gallery, out: Path, seed: int) -> dict:
    """One grey photo of enrolled person 0 under a random lamp, identified by its cones."""
    from capture import SyntheticBooth
    from capture._synth_photo import render_photo
    from facebooth.booth._cones import identify_image
    from facebooth.outputs._images import write_png
    from recognition import random_light_directions

    booth = SyntheticBooth(seed=seed)
    light = random_light_directions(1, seed=seed + 11, max_angle=60.0)[0]
    image, _ = render_photo(booth, 0, 1, light, seed=seed)
    png = write_png(out / "photo_lamp.png", np.rint(np.clip(image, 0, 1) * 65535).astype(np.uint16))
    result = identify_image(
        gallery, image, top_k=3, px_per_mm=1.0 / booth.rig.mm_per_pixel(), booth_id="demo-booth"
    )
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
