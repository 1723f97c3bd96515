"""Writing synthetic booth data sets: walkers with ground truth, the sphere, a manifest."""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from capture import ManifestEntry, SyntheticBooth, save_frameset, save_ground_truth, write_manifest
from facebooth._command import progress


def walker_folder(out: Path, subject: int, session: int) -> Path:
    return out / "walkers" / f"s{subject:04d}" / f"session{session}"


def write_synthetic_booth(
    out,
    *,
    subjects: int,
    sessions: int,
    seed: int,
    face_model=None,
    strangers: int = 0,
    motion: bool = True,
    first_subject: int = 0,
    overwrite: bool = False,
) -> dict:
    """Render and write a labelled synthetic data set into ``out``.

    Layout: ``calibration/sphere`` (the reference sphere's frame set),
    ``walkers/sNNNN/sessionK`` (frame set + ``truth.npz``/``truth.json``),
    ``manifest.csv``. Strangers (people never enrolled) are extra subjects numbered after
    the enrolled ones, one session each, labelled ``stranger`` in the manifest's session.
    The folder appears complete or not at all.
    """
    out = Path(out)
    if subjects < 1 or sessions < 1:
        raise ValueError(f"subjects and sessions must be at least 1; got {subjects} and {sessions}")
    if strangers < 0:
        raise ValueError(f"strangers must be non-negative; got {strangers}")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"output folder {out} is not empty (use --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        booth = SyntheticBooth(seed=seed, face_model=face_model)
        sphere, sphere_truth = booth.render_sphere()
        save_frameset(sphere, tmp / "calibration" / "sphere")
        save_ground_truth(sphere_truth, tmp / "calibration" / "sphere")
        jobs = [(first_subject + s, k, f"{k}") for s in range(subjects) for k in range(sessions)]
        jobs += [(first_subject + subjects + j, 0, "stranger") for j in range(strangers)]
        entries = []
        for subject, session, label in progress(jobs, desc="rendering walkers"):
            fs, truth = booth.render_walker(subject, session, motion=motion)
            folder = walker_folder(tmp, subject, session)
            save_frameset(fs, folder)
            save_ground_truth(truth, folder)
            entries.append(
                ManifestEntry(
                    subject=f"s{subject:04d}",
                    session=label,
                    path=folder,
                    truth=folder / "truth.npz",
                )
            )
        write_manifest(entries, tmp / "manifest.csv")
        if out.exists():
            shutil.rmtree(out)
        tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "subjects": subjects,
        "sessions": sessions,
        "strangers": strangers,
        "framesets": subjects * sessions + strangers,
        "seed": seed,
        "face_model": str(face_model) if face_model is not None else "procedural",
        "calibration": str(out / "calibration" / "sphere"),
        "manifest": str(out / "manifest.csv"),
    }
