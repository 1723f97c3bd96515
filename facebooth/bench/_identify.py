"""``facebooth bench identify``: the booth's acceptance test on a synthetic population.

Synthesises ``--subjects`` people with 3 sessions each (pose, expression, motion and
ambient light vary between sessions) plus ``--strangers`` never-enrolled walkers, trains
the descriptor and matcher on a disjoint synthetic training population (``--model
train``) or takes the model shipped with facebooth (``--model shipped``), enrols session
0 in a gallery (``--db``: a fresh SQLite file by default, or an empty PostgreSQL gallery),
and identifies sessions 1-2 and the strangers through the gallery. ``operating_point``
gives the FPIR and FNIR at the models' stored threshold.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from facebooth._command import add_count, emit
from facebooth.bench._args import (
    add_face_model,
    add_parser,
    add_seed,
    add_variation,
    add_workers,
)


def register(subparsers) -> None:
    p = add_parser(subparsers, "identify", run, "1:N identification through the gallery", __doc__)
    add_count(p, "--subjects", 100, "enrolled people (default 100)", least=2)
    add_count(p, "--strangers", 50, "never-enrolled walkers (default 50)", least=0)
    add_count(p, "--train-people", 80, "people of the training population (default 80)", least=4)
    add_count(p, "--sessions", 3, "sessions per person (default 3: enrol 0, probe 1..)", least=2)
    add_seed(p)
    add_face_model(p)
    add_variation(p)
    p.add_argument(
        "--model",
        choices=["train", "shipped"],
        default="train",
        help="train on --train-people (default), or the shipped model",
    )
    p.add_argument(
        "--matcher", default="within_scatter", choices=["within_scatter", "cosine", "euclidean"]
    )
    p.add_argument(
        "--db", default=None, metavar="URL", help="gallery for the run (default: a new SQLite file)"
    )
    add_workers(p)


def run(args) -> int:
    from facebooth.bench._environment import benchmark_environment

    with benchmark_environment():
        return _run(args)


def _gallery_run(gallery, args, booth, models, test):
    """Enrol session 0 of the enrolled people, search every other capture; time each search.

    Returns the probes, their descriptor vectors, the search times, the gallery's template
    matrix and backend, and the captures that failed.
    """
    from facebooth.bench._population import describable, split_ok
    from facebooth.booth import _services as _booth
    from gallery_db import CaptureData, TemplateData

    if gallery.count_subjects():
        raise ValueError(
            f"bench identify needs an empty gallery; {gallery.describe()} has subjects"
        )
    if models.source == "site":  # the shipped model is not stored: a gallery falls back to it
        _booth.store_models(gallery, models)
    test = describable(test, models.descriptor)
    ok, failed = split_ok(test)
    gallery_caps = [r for r in ok if r.session == "0" and r.subject.startswith("s")]
    probes = [r for r in ok if not (r.session == "0" and r.subject.startswith("s"))]
    vectors_g = models.descriptor.transform([r.aligned for r in gallery_caps]).astype(np.float32)
    for r, v in zip(gallery_caps, vectors_g, strict=True):
        cap = CaptureData(
            content_hash=f"synthetic-{args.seed}-{r.subject}-{r.session}",
            rig=booth.rig.name,
            templates=(TemplateData(_booth.TEMPLATE_KIND, models.template_version, v),),
            session=r.session,
        )
        gallery.enroll(r.subject, [cap])
    vectors_p = models.descriptor.transform([r.aligned for r in probes]).astype(np.float32)
    times = []
    for v in vectors_p:
        t0 = time.perf_counter()
        _booth.search(gallery, v, models, top_k=5)
        times.append(time.perf_counter() - t0)
    tm = gallery.template_matrix(_booth.TEMPLATE_KIND, models.template_version)
    return probes, vectors_p, times, tm, gallery.backend, ok, failed, test


def _failed(captures) -> list[dict]:
    return [{"subject": r.subject, "session": r.session, "reason": r.reason} for r in captures]


def _run(args) -> int:
    from facebooth.bench._environment import describe_environment
    from facebooth.bench._population import (
        median,
        operating_point,
        split_ok,
        synthetic_train_test,
        trainable,
    )
    from facebooth.booth import _services as _booth
    from gallery_db import Gallery
    from recognition import evaluate_scores

    t_start = time.perf_counter()
    shipped = args.model == "shipped"
    booth, train, test = synthetic_train_test(
        args, subjects=args.subjects, strangers=args.strangers, with_training=not shipped
    )
    _, train_failed = split_ok(train)
    train_ok, train_dropped = trainable(train)
    if shipped:
        from facebooth.booth._shipped import load_shipped_models

        models = load_shipped_models()
    else:
        # research: the operating points are measured on the test population, so a
        # threshold the training hold-out cannot support is reported, not refused
        models = _booth.train_models(
            [r.aligned for r in train_ok],
            [r.subject for r in train_ok],
            matcher=args.matcher,
            seed=args.seed,
            require_support=False,
        )

    tmp = None
    url = args.db
    if url is None:
        tmp = tempfile.TemporaryDirectory(prefix="facebooth-bench-")
        url = f"sqlite:///{Path(tmp.name) / 'gallery.sqlite'}"
    try:
        with Gallery(url, create=True) as gallery:
            probes, vectors_p, times, tm, backend, ok, failed, test = _gallery_run(
                gallery, args, booth, models, test
            )
        scores = models.matcher.score(vectors_p, tm.matrix)
        probe_ids, gallery_ids = [r.subject for r in probes], list(tm.subject_ids)
        figures = evaluate_scores(scores, probe_ids, gallery_ids, fpir=(0.1, 0.01, 0.003))
        op = operating_point(scores, probe_ids, gallery_ids, models)
    finally:
        if tmp is not None:
            tmp.cleanup()
    n_mated = sum(r.subject.startswith("s") for r in probes)
    payload = {
        "subjects": args.subjects,
        "probes": len(probes),
        "mated_probes": n_mated,
        "nonmated_probes": len(probes) - n_mated,
        "rank1": figures["rank1"],
        "rank5": figures["rank5"],
        "fnir_at_fpir": figures["fnir_at_fpir"],
        "eer": figures["eer"],
        "fta": (len(failed) + len(train_failed)) / max(len(test) + len(train), 1),
        "failed_captures": _failed(failed),
        "time_s": {
            "reconstruct_per_walker": median(r.reconstruct_s for r in ok),
            "identify_per_probe": median(times),
            "total": time.perf_counter() - t_start,
        },
        "backend": backend,
        "model": args.model,
        "matcher": models.matcher_name,
        "threshold": models.threshold,
        "threshold_supported": models.support is not None,
        "operating_point": op,
        "train_people": 0 if shipped else args.train_people,
        "train_people_used": len({r.subject for r in train_ok}),
        "train_failed_captures": _failed(train_failed),
        "face_model": args.face_model or "procedural",
        "seed": args.seed,
        "environment": describe_environment(),
    }
    text = (
        f"rank-1 {payload['rank1']:.4f}, rank-5 {payload['rank5']:.4f}, FNIR at FPIR 0.01 "
        f"{payload['fnir_at_fpir']['0.01']:.4f} over {len(probes)} probes ({backend}); at the "
        f"{args.model} threshold {models.threshold:.4f} (FMR {models.target_fmr:g}): FPIR "
        f"{op['fpir']:.4f}, FNIR {op['fnir']:.4f}; "
        f"reconstruct {payload['time_s']['reconstruct_per_walker']:.3f} s/walker, identify "
        f"{payload['time_s']['identify_per_probe'] * 1000:.1f} ms/probe"
    )
    emit(args, payload, text)
    return 0
