"""Building the shipped recognition model from the synthetic booth (``facebooth model build``).

A population of synthetic people (procedural faces, ids far from every benchmark's and
evaluation's), each captured in several sessions with pose and expression variation, goes
through the booth's own pipeline; the descriptor and the matcher learn from most of the
people, and the threshold, its bootstrap interval and the score calibration come from the
held-out others. The model written is then read back and the held-out threshold measured
again with what was read (the file stores float32), to show that the rounding moves it by
nothing that matters.
"""

from __future__ import annotations

import os

import numpy as np

SHIPPED_SUBJECT_OFFSET = 2_000_000
"""Ids of the model's people: disjoint from the benchmarks' (0...) and their training
populations (100000...)."""


def build_model(
    out,
    *,
    people: int = 1000,
    sessions: int = 3,
    holdout: float = 0.3,
    seed: int = 0,
    variation=("expression", "pose"),
    target_fmr: float = 1e-3,
    matcher: str = "within_scatter",
    n_boot: int = 200,
    workers=None,
    name: str | None = None,
    command: str | None = None,
) -> dict:
    """Render, reconstruct and learn; write the model file ``out``; its figures (JSON-able).

    Parameters
    ----------
    out : path
        The model file to write (see :mod:`facebooth.booth._shipped`).
    people, sessions : int
        The synthetic population: ``people`` persons x ``sessions`` passes each.
    holdout : float
        Share of the people held out for the threshold.
    variation : iterable of str
        Passed to :class:`capture.SyntheticBooth`.
    """
    from capture import check_variation
    from facebooth.bench._population import (
        booth_calibration,
        describable,
        population_jobs,
        process_synthetic,
        trainable,
    )
    from facebooth.booth._services import check_training_plan, holdout_people, train_models
    from facebooth.booth._shipped import SHIPPED_NAME, read_model_file, write_model_file
    from recognition import ImpostorTailCalibration, nonmated_pairs

    variation = sorted(check_variation(variation))
    jobs = population_jobs(people, sessions, 0, first=SHIPPED_SUBJECT_OFFSET)
    check_training_plan([j[2] for j in jobs], holdout=holdout, target_fmr=target_fmr, seed=seed)
    _booth, calibration = booth_calibration(seed)
    results = process_synthetic(
        jobs,
        seed=seed,
        face_model=None,
        calibration=calibration,
        workers=workers,
        desc="model population",
        variation=variation,
    )
    kept, dropped = trainable(results)
    labels = [r.subject for r in kept]
    models = train_models(
        [r.aligned for r in kept],
        labels,
        matcher=matcher,
        target_fmr=target_fmr,
        holdout=holdout,
        seed=seed,
        n_boot=n_boot,
    )
    provenance = {
        "name": name or SHIPPED_NAME,
        "command": command,
        "synthetic_booth": {
            "seed": seed,
            "faces": "procedural",
            "people": people,
            "sessions": sessions,
            "variation": variation,
            "first_subject": SHIPPED_SUBJECT_OFFSET,
        },
        "holdout": holdout,
        "matcher": matcher,
        "captures_used": len(kept),
        "captures_refused": sum(r.aligned is None for r in results),
        "people_dropped": len(dropped),
    }
    sha = write_model_file(out, models, provenance)
    # the figures of the file as written (float32): rescore the held-out people with it
    loaded, _header = read_model_file(out)
    held = holdout_people(np.unique(labels), holdout, seed)
    # (the faces the descriptor cannot describe are left out, as training left them out)
    hold = describable([r for r in kept if r.subject in held], loaded.descriptor)
    hold = [r for r in hold if r.aligned is not None]
    X = loaded.descriptor.transform([r.aligned for r in hold])
    _mated, nonmated = nonmated_pairs(loaded.matcher.score(X, X), [r.subject for r in hold])
    reloaded = ImpostorTailCalibration().fit(nonmated).threshold_at(target_fmr)
    return {
        "file": str(out),
        "sha256": sha,
        "bytes": int(os.path.getsize(out)),
        "provenance": provenance,
        "threshold": loaded.threshold,
        "target_fmr": loaded.target_fmr,
        "support": {k: v for k, v in loaded.support.to_dict().items() if k != "calibration"},
        "reloaded_threshold": reloaded,
        "template_dim": int(X.shape[1]),
    }
