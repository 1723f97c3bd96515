"""Synthetic populations through the whole pipeline, for benchmarks and evaluations.

Each walker is rendered by the synthetic booth, reconstructed by the booth's pipeline
(:func:`facebooth.booth._walker.reconstruct_walker`) and aligned to the canonical grid. Work
is spread over ``workers`` processes; results come back in job order, so figures do not
depend on the number of workers.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np

from facebooth._command import progress


@dataclass
class ProcessedCapture:
    """One synthetic walker after the pipeline: aligned face or the reason it failed."""

    subject: str
    session: str
    aligned: object | None
    reason: str | None
    reconstruct_s: float


_STATE = {}


def _init(seed, face_model, calibration, motion, variation=()):
    from capture import SyntheticBooth

    _STATE["booth"] = SyntheticBooth(seed=seed, face_model=face_model, variation=variation)
    _STATE["calibration"] = calibration
    _STATE["motion"] = motion


def _run(job) -> ProcessedCapture:
    from facebooth.booth._services import align
    from facebooth.booth._walker import CaptureRejected, reconstruct_walker

    subject, session, label_subject, label_session = job
    booth = _STATE["booth"]
    fs, _truth = booth.render_walker(subject, session, motion=_STATE["motion"])
    t0 = time.perf_counter()
    try:
        recon, _ = reconstruct_walker(fs, _STATE["calibration"], booth.rig)
        elapsed = time.perf_counter() - t0
        aligned = align(recon)
    except (CaptureRejected, ValueError) as exc:
        return ProcessedCapture(
            label_subject, label_session, None, str(exc), time.perf_counter() - t0
        )
    return ProcessedCapture(label_subject, label_session, aligned, None, elapsed)


def process_synthetic(
    jobs, *, seed, face_model, calibration, motion=True, workers=None, desc=None, variation=()
):
    """Render, reconstruct and align every job ``(subject, session, label, session_label)``.

    ``variation`` widens the passes' pose and expression (see ``capture.SyntheticBooth``).
    """
    jobs = list(jobs)
    workers = default_workers() if workers is None else int(workers)
    if workers <= 1:
        _init(seed, face_model, calibration, motion, variation)
        return [_run(j) for j in progress(jobs, total=len(jobs), desc=desc)]
    import multiprocessing as mp

    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init,
        initargs=(seed, face_model, calibration, motion, variation),
    ) as pool:
        return list(progress(pool.map(_run, jobs, chunksize=4), total=len(jobs), desc=desc))


def default_workers() -> int:
    return max(1, min(4, os.cpu_count() or 1))


def booth_calibration(seed: int, face_model=None):
    """The synthetic booth's calibration from its own reference sphere."""
    from capture import SyntheticBooth
    from facebooth.booth._calibrate import calibrate_rig

    booth = SyntheticBooth(seed=seed, face_model=face_model)
    sphere, _ = booth.render_sphere()
    calibration, _outline, _frames = calibrate_rig(sphere, booth.rig)
    return booth, calibration


TRAIN_SUBJECT_OFFSET = 100000  # training people are other people: ids far from the test ones


def population_jobs(
    subjects: int, sessions: int, strangers: int, *, first: int = 0, stranger_sessions=(0,)
):
    """Jobs for ``subjects`` people x ``sessions`` plus ``strangers`` never-enrolled walkers."""
    jobs = [
        (first + s, k, f"s{first + s:06d}", str(k))
        for s in range(subjects)
        for k in range(sessions)
    ]
    for j in range(strangers):
        sid = first + subjects + j
        for k in stranger_sessions:
            jobs.append((sid, k, f"x{sid:06d}", f"stranger{k}"))
    return jobs


def split_ok(results):
    ok = [r for r in results if r.aligned is not None]
    failed = [r for r in results if r.aligned is None]
    return ok, failed


def describable(results, descriptor):
    """The captures with the failures of the descriptor's coverage check added.

    An accepted capture whose aligned face covers less than the descriptor's
    ``min_valid`` share of its support cannot be described; it becomes a failed capture
    (counted in the failure-to-acquire rate, as the booth refuses it), not an error.
    """
    ok = [r for r in results if r.aligned is not None]
    if not ok:
        return list(results)
    cover = descriptor.support_coverage([r.aligned for r in ok])
    cover = dict(zip(map(id, ok), cover, strict=True))
    need = float(descriptor.min_valid)
    out = []
    for r in results:
        c = cover.get(id(r))
        if c is not None and c < need:
            reason = (
                f"descriptor: the face covers {c:.0%} of the descriptor's support "
                f"(at least {need:.0%} needed)"
            )
            r = ProcessedCapture(r.subject, r.session, None, reason, r.reconstruct_s)
        out.append(r)
    return out


def trainable(results):
    """The accepted captures of the people accepted at least twice (what training needs).

    Returns ``(kept, dropped)``: the kept captures, and the people (sorted) left out
    because the pipeline accepted fewer than two of their captures.
    """
    ok = [r for r in results if r.aligned is not None]
    counts = {}
    for r in ok:
        counts[r.subject] = counts.get(r.subject, 0) + 1
    people = sorted({r.subject for r in results})
    dropped = [p for p in people if counts.get(p, 0) < 2]
    keep = set(people) - set(dropped)
    return [r for r in ok if r.subject in keep], dropped


def median(values) -> float:
    values = list(values)
    return float(np.median(values)) if values else float("nan")


def synthetic_train_test(args, *, subjects: int, strangers: int, with_training: bool = True):
    """A disjoint synthetic training population and a test population, through the pipeline.

    ``args`` are the parsed options ``--seed``, ``--face-model``, ``--sessions``,
    ``--train-people`` and ``--workers`` that the identification benchmark and evaluation
    share. Returns ``(booth, train, test)``: the booth, and the processed captures of
    ``train_people`` x ``sessions`` training people and of ``subjects`` x ``sessions``
    test people plus ``strangers`` never-enrolled walkers. With ``with_training`` False (a
    shipped model), the training population is not made: ``train`` is an empty list.
    """
    booth, calibration = booth_calibration(args.seed, args.face_model)
    common = {
        "seed": args.seed,
        "face_model": args.face_model,
        "calibration": calibration,
        "workers": args.workers,
        "variation": args.variation,
    }
    train_jobs = population_jobs(args.train_people, args.sessions, 0, first=TRAIN_SUBJECT_OFFSET)
    train = process_synthetic(train_jobs, desc="training people", **common) if with_training else []
    test = process_synthetic(
        population_jobs(subjects, args.sessions, strangers), desc="test walkers", **common
    )
    return booth, train, test


def operating_point(scores, probe_ids, gallery_ids, models) -> dict:
    """FPIR and FNIR of a 1:N search at the models' stored threshold (JSON-able).

    Parameters
    ----------
    scores : ndarray of shape (n_probes, n_gallery)
    probe_ids, gallery_ids : sequence of str
    models : facebooth.booth._services.BoothModels
    """
    from recognition import identification_at_threshold

    op = identification_at_threshold(scores, probe_ids, gallery_ids, models.threshold)
    return {
        "threshold": models.threshold,
        "fmr_nominal": models.target_fmr,
        "fpir": op.false_rate,
        "fnir": op.miss_rate,
        "n_nonmated_searches": op.n_nonmated,
        "n_mated_searches": op.n_mated,
        "smallest_measurable_fpir": 1.0 / op.n_nonmated if op.n_nonmated else None,
    }
