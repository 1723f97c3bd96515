"""``facebooth train --manifest FILE``: adapt the models to a site's own population.

A gallery without models of its own identifies with the model shipped with facebooth.
``train`` replaces it by a descriptor, matcher and threshold learned from the site's own
people. The manifest lists the training population (at least 10 people captured at
least twice each, who need not be enrolled). A share of the people is held out to
measure the decision threshold at ``--target-fmr`` with a bootstrap interval; the
held-out captures must give at least 3/FMR non-mated comparisons (e.g. 3,000 for 1e-3,
about 45 held-out people with two captures each): a smaller population is refused
before any reconstruction, with the figures. The models become the gallery's active
ones. Templates made with an earlier descriptor no longer match: re-enrol.
"""

from __future__ import annotations

from facebooth._command import add_command, add_json_flag, emit, float_in, progress
from facebooth.cli._context import add_booth_flags, booth_from_args


def register(subparsers) -> None:
    p = add_command(
        subparsers, "train", run, "train the recognition models from a labelled population", __doc__
    )
    p.add_argument("--manifest", required=True, help="training manifest (CSV or JSON)")
    p.add_argument(
        "--matcher", default="within_scatter", choices=["within_scatter", "cosine", "euclidean"]
    )
    p.add_argument(
        "--target-fmr",
        type=float_in(0, 1, lo_open=True, hi_open=True),
        default=1e-3,
        help="false-match rate of the threshold (default 1e-3)",
    )
    p.add_argument(
        "--holdout",
        type=float_in(0, 0.9, hi_open=True),
        default=0.3,
        help="share of people held out for the threshold (default 0.3)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the hold-out split")
    add_booth_flags(p)
    add_json_flag(p)


def run(args) -> int:
    from capture import read_manifest

    entries = read_manifest(args.manifest)
    with booth_from_args(args, need_models=False) as booth:
        models, labels, refused = booth.train(
            entries,
            matcher=args.matcher,
            target_fmr=args.target_fmr,
            holdout=args.holdout,
            seed=args.seed,
            progress=lambda items: progress(items, desc="reconstructing"),
        )
        stale = booth.gallery.count_subjects()
    support = None if models.support is None else models.support.to_dict()
    if support is not None:
        support.pop("calibration")
    payload = {
        "support": support,
        "people": len(set(labels)),
        "captures": len(labels),
        "refused": refused,
        "matcher": args.matcher,
        "threshold": models.threshold,
        "target_fmr": models.target_fmr,
        "template_version": models.template_version,
        "descriptor_model_id": models.descriptor_id,
        "matcher_model_id": models.matcher_id,
        "enrolled_subjects_to_re_enrol": stale,
    }
    text = (
        f"trained on {payload['people']} people ({payload['captures']} captures, {len(refused)} refused); "
        f"threshold {models.threshold:.4f} at FMR {models.target_fmr:g}"
    )
    if support is not None:
        text += (
            f" (95% interval {support['interval'][0]:.4f}-{support['interval'][1]:.4f}, from "
            f"{support['n_nonmated']} non-mated comparisons of {support['n_people']} held-out people)"
        )
    text += f"; template version {models.template_version}"
    if stale:
        text += (
            f"\n{stale} enrolled subjects have templates of an earlier descriptor: re-enrol them"
        )
    emit(args, payload, text)
    return 0
