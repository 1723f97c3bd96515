"""``facebooth eval identify``: identification and verification figures with plots.

Two ways to give the data:

- ``--synthetic N``: N synthetic people x ``--sessions`` plus ``--strangers`` non-mated
  walkers (``--variation expression,pose`` widens the passes' expressions and head
  turns); session 0 is the gallery, the later sessions and the strangers the probes.
- ``--manifest FILE --train-manifest FILE --calibration CAL``: labelled frame sets of
  your own; ``--gallery-sessions`` and ``--probe-sessions`` say which sessions form the
  gallery and the probes (probes of people absent from the gallery are the non-mated
  searches). The training subjects must be disjoint from the test subjects.

``--model shipped`` (the default) evaluates the model shipped with facebooth (trained on
other, procedural synthetic people) and reports FPIR and FNIR at its stored threshold;
``--model train`` trains the descriptor on a disjoint population (``--train-people``
synthetic people, or ``--train-manifest``) and evaluates every matcher (Euclidean,
cosine, within-person scatter) on it. Outputs in ``--out``: CMC, DET and score-histogram PNGs, a CSV of every
score, ``report.md`` and ``summary.json``; metric names follow ISO/IEC 19795-1 (FMR,
FNMR, FTA) and NIST FRTE (FNIR, FPIR); confidence intervals by bootstrap over subjects.
"""

from __future__ import annotations

from pathlib import Path

from facebooth._command import add_count, emit, progress
from facebooth._errors import UsageError
from facebooth.bench._args import (
    add_face_model,
    add_parser,
    add_seed,
    add_variation,
    add_workers,
)

MATCHER_NAMES = ("euclidean", "cosine", "within_scatter")


def register(subparsers) -> None:
    p = add_parser(
        subparsers, "identify", run, "identification/verification metrics with plots", __doc__
    )
    add_count(p, "--synthetic", None, "N synthetic subjects", least=2, metavar="N")
    add_count(p, "--sessions", 3, "sessions per synthetic subject (default 3)", least=2)
    p.add_argument(
        "--strangers", type=int, default=None, help="non-mated synthetic walkers (default N/2)"
    )
    add_count(p, "--train-people", 80, "synthetic training people (default 80)", least=4)
    p.add_argument(
        "--model",
        choices=["shipped", "train"],
        default="shipped",
        help="the shipped model (default), or one trained on --train-people/--train-manifest",
    )
    add_face_model(p)
    add_variation(p)
    p.add_argument("--manifest", default=None, help="labelled test manifest (CSV or JSON)")
    p.add_argument(
        "--train-manifest", default=None, help="labelled training manifest (disjoint subjects)"
    )
    p.add_argument("--calibration", default=None, help="calibration folder for --manifest data")
    p.add_argument("--rig", default="photoface-default", help="rig of --manifest data")
    p.add_argument(
        "--gallery-sessions", default="0", help="sessions that form the gallery (default 0)"
    )
    p.add_argument(
        "--probe-sessions", default=None, help="sessions that form the probes (default: the others)"
    )
    add_seed(p, "booth seed and bootstrap seed (default 0)")
    p.add_argument(
        "--bootstrap", type=int, default=200, help="bootstrap replicates (default 200; 0: none)"
    )
    add_workers(p)
    p.add_argument("--out", default="eval-identify", help="output folder (default ./eval-identify)")


def _manifest_captures(entries, calibration, rig, desc):
    from capture import load_frameset
    from facebooth.bench._population import ProcessedCapture
    from facebooth.booth._services import align
    from facebooth.booth._walker import CaptureRejected, reconstruct_walker

    out = []
    for e in progress(entries, desc=desc):
        try:
            recon, _ = reconstruct_walker(load_frameset(e.path), calibration, rig)
            out.append(
                ProcessedCapture(
                    e.subject, e.session, align(recon), None, recon.timings.get("total", 0.0)
                )
            )
        except (CaptureRejected, ValueError, OSError) as exc:
            out.append(ProcessedCapture(e.subject, e.session, None, str(exc), 0.0))
    return out


def run(args) -> int:
    from facebooth.bench._environment import benchmark_environment

    with benchmark_environment():
        return _run(args)


def _synthetic_captures(args):
    """Training and test captures of the synthetic booth, and their description."""
    from facebooth.bench._population import synthetic_train_test

    strangers = args.synthetic // 2 if args.strangers is None else args.strangers
    trained = args.model == "train"
    _booth_obj, train, test = synthetic_train_test(
        args, subjects=args.synthetic, strangers=strangers, with_training=trained
    )
    varied = ",".join(sorted(args.variation)) or "default"
    data = (
        f"synthetic booth (seed {args.seed}, faces: {args.face_model or 'procedural'}, variation "
        f"{varied}): {args.synthetic} subjects x {args.sessions} sessions + {strangers} non-mated walkers"
    )
    if trained:
        data += f"; training population {args.train_people} other people x {args.sessions} sessions"
    return train, test, data


def _manifest_captures_of(args):
    """Training and test captures of the labelled manifests, and their description."""
    from capture import load_rig, read_manifest
    from facebooth.booth._calibration_io import load_calibration

    if not args.calibration or (args.model == "train" and not args.train_manifest):
        raise UsageError(
            "--manifest needs --calibration, and with --model train a --train-manifest"
        )
    test_entries = read_manifest(args.manifest)
    train_entries = read_manifest(args.train_manifest) if args.train_manifest else []
    shared = sorted({e.subject for e in test_entries} & {e.subject for e in train_entries})
    if shared:
        raise ValueError(
            f"training and test subjects must be disjoint; {len(shared)} appear in both "
            f"(e.g. {', '.join(shared[:5])})"
        )
    rig = load_rig(args.rig)
    calibration = load_calibration(args.calibration, rig=rig.name, n_lights=rig.n_lights)
    train = (
        _manifest_captures(train_entries, calibration, rig, "training")
        if args.model == "train"
        else []
    )
    test = _manifest_captures(test_entries, calibration, rig, "test")
    data = f"manifest {args.manifest} ({len(test_entries)} captures)"
    if args.model == "train":
        data += f"; training manifest {args.train_manifest}"
    return train, test, data


def _failed(captures) -> list[dict]:
    return [
        {"subject": r.subject, "session": r.session, "reason": r.reason}
        for r in captures
        if r.aligned is None
    ]


def _run(args) -> int:
    from facebooth.bench._population import describable, operating_point, trainable
    from facebooth.booth import _services as _booth
    from facebooth.outputs._report import write_identification_evaluation

    synthetic = args.synthetic is not None
    if synthetic == (args.manifest is not None):
        raise UsageError(
            "give either --synthetic N or --manifest FILE (with --train-manifest and --calibration)"
        )
    gallery_sessions = set(args.gallery_sessions.split(","))
    probe_sessions = set(args.probe_sessions.split(",")) if args.probe_sessions else None
    train, test, data = _synthetic_captures(args) if synthetic else _manifest_captures_of(args)
    train_ok, train_dropped = trainable(train)
    if args.model == "shipped":
        from facebooth.booth._shipped import load_shipped_models

        models = load_shipped_models()
    else:
        models = _booth.train_models(
            [r.aligned for r in train_ok],
            [r.subject for r in train_ok],
            seed=args.seed,
            require_support=False,
        )
    test = describable(test, models.descriptor)
    # (the few training faces the descriptor cannot describe were left out of its fit)
    train_ok = [r for r in describable(train_ok, models.descriptor) if r.aligned is not None]
    ok = [r for r in test if r.aligned is not None]
    fta = sum(r.aligned is None for r in test) / max(len(test), 1)
    gallery = [r for r in ok if r.session in gallery_sessions and not r.subject.startswith("x")]
    probes = [
        r
        for r in ok
        if r.session not in gallery_sessions
        and (probe_sessions is None or r.session in probe_sessions or r.subject.startswith("x"))
    ]
    if not gallery or not probes:
        raise ValueError(
            f"no gallery ({len(gallery)}) or no probe ({len(probes)}) captures for the sessions given"
        )
    descriptor = models.descriptor
    G = descriptor.transform([r.aligned for r in gallery])
    P = descriptor.transform([r.aligned for r in probes])
    scores = {}
    if args.model == "shipped":
        yt = []
        scores[models.matcher_name] = models.matcher.score(P, G)
        trained_on = f"the shipped model {models.template_version}"
    else:
        Xt = descriptor.transform([r.aligned for r in train_ok])
        yt = [r.subject for r in train_ok]
        for name in MATCHER_NAMES:
            m = _booth._make_matcher(name, descriptor).fit(Xt, yt)
            scores[name] = m.score(P, G)
        trained_on = f"descriptor {descriptor.version} trained on {len(set(yt))} disjoint people"
    protocol = (
        f"gallery: sessions {sorted(gallery_sessions)} ({len(gallery)} captures); probes: "
        f"{'the other sessions' if probe_sessions is None else sorted(probe_sessions)} and non-mated walkers "
        f"({len(probes)} captures); {trained_on}"
    )
    result = write_identification_evaluation(
        Path(args.out),
        scores,
        [r.subject for r in probes],
        [r.subject for r in gallery],
        data=data,
        protocol=protocol,
        seed=args.seed,
        fta=fta,
        n_boot=args.bootstrap,
        fpir=(0.1, 0.01, 0.003, 0.001),
    )
    payload = {
        "subjects": args.synthetic if synthetic else len({r.subject for r in gallery}),
        **result,
    }
    payload["failed_captures"] = _failed(test)
    payload["model"] = args.model
    if args.model == "shipped":
        payload["operating_point"] = operating_point(
            scores[models.matcher_name],
            [r.subject for r in probes],
            [r.subject for r in gallery],
            models,
        )
    payload["training"] = {
        "people_used": len(set(yt)),
        "captures_used": len(yt),
        "people_dropped": train_dropped,
        "failed_captures": _failed(train),
    }
    best = payload.get("best_matcher")
    text = (
        f"best matcher {best}: rank-1 {payload['rank1']:.4f}, EER {payload['eer']:.4f}, FNIR at FPIR 0.003 "
        f"{payload['fnir_at_fpir'].get('0.003', float('nan')):.4f}, FTA {fta:.4f}; report in {args.out}/report.md"
    )
    emit(args, payload, text)
    return 0
