"""The demo: the synthetic booth end to end, written under one folder."""

from __future__ import annotations

from pathlib import Path

from capture import load_frameset, load_ground_truth, read_manifest
from facebooth._images import write_png
from facebooth._overview import frames_overview
from facebooth._synthesis import write_synthetic_booth


def run_demo(out: Path, *, subjects: int = 4, seed: int = 0) -> dict:
    """Render a small booth session into ``out/booth`` and picture one walker."""
    out = Path(out)
    data = out / "booth"
    summary = write_synthetic_booth(
        data, subjects=subjects, sessions=2, seed=seed, strangers=1, overwrite=True
    )
    entries = read_manifest(summary["manifest"])
    first = entries[0]
    fs = load_frameset(first.path)
    truth = load_ground_truth(first.path)
    picture = write_png(
        out / "walker_overview.png",
        frames_overview(fs.frames - fs.dark, truth.normals, labels=fs.light_ids),
    )
    summary = {**summary, "overview_png": str(picture)}
    lines = [
        f"synthetic booth (seed {seed}): {summary['framesets']} walkers of {subjects} subjects + 1 stranger",
        f"  frame sets and ground truth: {data}",
        f"  reference sphere:            {summary['calibration']}",
        f"  manifest:                    {summary['manifest']}",
        f"  walker overview (PNG):       {picture}",
    ]
    return {"summary": summary, "text": "\n".join(lines)}
