"""``facebooth eval yaleb``: the Yale Face Database B protocol (illumination cones vs 2-D methods).

Train on subset 1 (7 images per subject, lights within 12 degrees of the camera axis),
test on subsets 2-5; error rates per subset for correlation, Eigenfaces (with and without
the first three components), the 3-D linear subspace, the exact cones with attached or cast
shadows, and the k-D subspace approximation of the cast-shadow cone. The cones are built
per subject from calibrated photometric stereo of the subset-1 images (light directions from
the file names) and a Poisson-integrated height; by default the rays use the normals of
that integrated height with the albedo refitted (``--normals``), and a probe's distance to a
cone is the robust Huber NNLS distance (``--loss``; the least-squares NNLS figures are
reported too, as ``cones_attached_l2`` and ``cones_cast_l2``). Frames flagged ``.pgm.bad``
stay in the test sets, as in the literature.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from facebooth._benchenv import benchmark_environment, describe_environment
from facebooth._data import datasets_root
from facebooth._errors import CommandError, UsageError
from facebooth._output import add_json_flag, emit, progress

METHODS = (
    "correlation",
    "eigenfaces",
    "eigenfaces_wo3",
    "linear_subspace",
    "cones_attached",
    "cones_cast",
    "cones_cast_subspace",
)
TEST_SUBSETS = (2, 3, 4, 5)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "yaleb",
        help="Yale B protocol: train on subset 1, error rates on subsets 2-5",
        description=__doc__,
    )
    p.add_argument("--data", type=Path, default=None, help="the cropped Yale B folder")
    p.add_argument("--out", type=Path, default=None, help="write report.md, results.json, PNGs")
    p.add_argument("--subjects", nargs="+", default=None, help="subject names or numbers")
    p.add_argument("--rays", type=int, default=80, help="extreme rays per cone (default 80)")
    p.add_argument(
        "--dims", type=int, default=11, help="dimension of the cone subspace (default 11)"
    )
    p.add_argument(
        "--size", type=int, nargs=2, default=(48, 42), metavar=("H", "W"), help="image grid"
    )
    p.add_argument(
        "--height-scale",
        type=float,
        default=0.6,
        help="height factor for the cast-shadow test (default 0.6)",
    )
    p.add_argument(
        "--extra",
        choices=("none", "train"),
        default="train",
        help="extra cone generators: the subject's real training images (default) or none",
    )
    p.add_argument(
        "--normals",
        choices=("integrated", "ps"),
        default="integrated",
        help="cone normals: of the integrated height, albedo refitted (default), or the raw "
        "photometric-stereo normals",
    )
    p.add_argument(
        "--loss",
        choices=("huber", "l2"),
        default="huber",
        help="cone distance: robust Huber NNLS (default) or least-squares NNLS",
    )
    p.add_argument(
        "--huber-threshold",
        type=float,
        default=0.5,
        help="Huber threshold in units of the robust spread (1.4826 MAD) of the least-squares "
        "residuals (default 0.5)",
    )
    p.add_argument(
        "--huber-iter", type=int, default=2, help="Huber reweighting iterations (default 2)"
    )
    p.add_argument(
        "--shortlist",
        type=int,
        default=None,
        help="robust distances only to the SHORTLIST cones nearest by least squares "
        "(default: to every cone; a shortlist of 5 loses a third of the gain)",
    )
    p.add_argument("--eigenfaces", type=int, default=20, help="Eigenface components (20)")
    p.add_argument("--worst", type=int, default=12, help="worst probes to show (12)")
    add_json_flag(p)
    p.set_defaults(func=run)


def _data_dir(arg):
    if arg is not None:
        return Path(arg)
    root = datasets_root()
    if root is None:
        raise UsageError("no --data given and no research data folder found (set FACEBOOTH_DATA)")
    return root / "yaleb_cropped"


def build_cones(train, k, *, rays, dims, height_scale, extra, shadows, surface="integrated"):
    """Photometric stereo + integration + cone template for subject index ``k``.

    With ``surface="integrated"`` the cone uses the normals of the integrated height (which
    are integrable, so the noise of seven near-frontal lights is smoothed away) and the
    albedo refitted to them; with ``"ps"`` the raw photometric-stereo normals and albedo.
    """
    import reconstruct
    from recognition import cone_template, fit_albedo, height_normals, photometric_stereo

    sel = train.labels == k
    albedo, normals = photometric_stereo(train.images[sel], train.light_directions[sel])
    ok = np.all(np.isfinite(normals), axis=-1) & (normals[..., 2] > 0.05)
    if ok.mean() < 0.5:
        raise CommandError(
            f"photometric stereo of {train.subjects[k]} gave normals on only {ok.mean():.0%} "
            "of the pixels"
        )
    normals = np.where(ok[..., None], normals, np.array([0.0, 0.0, 1.0]))
    albedo = np.where(ok, albedo, 0.0)
    height = reconstruct.integrate(normals)
    if surface == "integrated":
        normals = height_normals(height)
        albedo = fit_albedo(train.images[sel], train.light_directions[sel], normals)
        albedo = np.where(np.isfinite(albedo), albedo, 0.0)
    gens = train.images[sel] if extra == "train" else None
    return cone_template(
        albedo,
        normals,
        height,
        n_rays=rays,
        dims=dims,
        shadows=shadows,
        height_scale=height_scale,
        extra=gens,
    )


def _error_rates(pred, test):
    return {
        str(s): float(np.mean(pred[test.subset == s] != test.labels[test.subset == s]))
        for s in TEST_SUBSETS
    }


def evaluate(data, args):
    """Run the protocol on a loaded :class:`capture.YaleBSet`; return the result dict."""
    from recognition import (
        ConeMatcher,
        CorrelationClassifier,
        EigenfacesClassifier,
        LinearSubspaceClassifier,
    )

    train = data.select(data.subset == 1)
    test = data.select(data.subset > 1)
    n_train = len(train.labels)
    n_eig = max(1, min(int(args.eigenfaces), n_train - 4))
    classifiers = {
        "correlation": CorrelationClassifier(),
        "eigenfaces": EigenfacesClassifier(n_components=n_eig),
        "eigenfaces_wo3": EigenfacesClassifier(n_components=n_eig, drop_first=3),
        "linear_subspace": LinearSubspaceClassifier(dims=3),
    }
    preds, scores = {}, {}
    for name, clf in classifiers.items():
        clf.fit(train.images, train.labels)
        scores[name] = clf.decision_function(test.images)
        preds[name] = clf.classes_[np.argmax(scores[name], axis=1)]

    n_subj = len(data.subjects)
    opts = dict(
        rays=args.rays, height_scale=args.height_scale, extra=args.extra, surface=args.normals
    )
    t0 = time.perf_counter()
    cast = [
        build_cones(train, k, dims=args.dims, shadows="cast", **opts)
        for k in progress(range(n_subj), total=n_subj, desc="cones (cast)")
    ]
    build_per_subject = (time.perf_counter() - t0) / n_subj
    attached = [
        build_cones(train, k, dims=args.dims, shadows="attached", **opts)
        for k in progress(range(n_subj), total=n_subj, desc="cones (attached)")
    ]
    labels = np.arange(n_subj)
    robust = dict(
        loss="huber",
        threshold=args.huber_threshold,
        shortlist=args.shortlist,
        n_iter=args.huber_iter,
    )
    runs = [
        ("cones_attached", attached, "cone", robust if args.loss == "huber" else {}),
        ("cones_cast", cast, "cone", robust if args.loss == "huber" else {}),
        ("cones_cast_subspace", cast, "subspace", {}),
    ]
    if args.loss == "huber":
        runs += [("cones_attached_l2", attached, "cone", {}), ("cones_cast_l2", cast, "cone", {})]
    for name, temps, method, kw in runs:
        m = ConeMatcher(method, **kw).fit(temps, labels)
        t0 = time.perf_counter()
        scores[name] = m.decision_function(test.images)
        if name == "cones_cast":
            classify_per_probe = (time.perf_counter() - t0) / len(test.labels)
        preds[name] = labels[np.argmax(scores[name], axis=1)]

    error_rate = {name: _error_rates(preds[name], test) for name in preds}
    failures = {}
    for name in ("cones_attached", "cones_cast", "cones_cast_subspace"):
        wrong = np.flatnonzero(preds[name] != test.labels)
        s = scores[name]
        own = s[np.arange(len(s)), test.labels]
        margin = s[np.arange(len(s)), preds[name]] - own  # how much closer the wrong cone is
        order = wrong[np.argsort(-margin[wrong])]
        failures[name] = [
            {
                "probe": test.names[i],
                "subset": int(test.subset[i]),
                "subject": data.subjects[test.labels[i]],
                "predicted": data.subjects[preds[name][i]],
                "bad_frame": bool(test.bad[i]),
                "distance_own": float(-own[i]),
                "distance_predicted": float(-s[i, preds[name][i]]),
            }
            for i in order
        ]
    counts = {
        str(s): int(np.sum(test.subset == s) if s > 1 else np.sum(train.subset == 1))
        for s in (1, *TEST_SUBSETS)
    }
    result = {
        "subjects": n_subj,
        "train_subset": 1,
        "error_rate": error_rate,
        "time_s": {
            "build_per_subject": build_per_subject,
            "classify_per_probe": classify_per_probe,
        },
        "counts": {
            "images_per_subset": counts,
            "bad_frames_in_test": int(test.bad.sum()),
            "subject_names": list(data.subjects),
        },
        "config": {
            "image_size": list(data.images.shape[1:]),
            "rays": args.rays,
            "dims": args.dims,
            "height_scale": args.height_scale,
            "extra_generators": args.extra,
            "eigenfaces_components": n_eig,
            "surface": "calibrated photometric stereo of subset 1 + reconstruct.integrate (Poisson)"
            + (
                "; cone normals of the integrated height, albedo refitted"
                if args.normals == "integrated"
                else "; cone normals from photometric stereo"
            ),
            "cone_distance": (
                f"Huber NNLS (threshold {args.huber_threshold} x 1.4826 MAD of the "
                f"least-squares residuals, {args.huber_iter} reweightings, "
                + (
                    "every cone)"
                    if args.shortlist is None
                    else f"shortlist of {args.shortlist} by least squares)"
                )
                if args.loss == "huber"
                else "least-squares NNLS"
            ),
            "bad_frames": "kept in the test sets, as in the literature",
        },
        "failures": failures,
        "error_sources": _error_sources(failures["cones_cast"]),
    }
    return result, (cast, test, preds, scores)


def _error_sources(failures):
    """Counts of the misclassified probes by subject, by light and by the .bad flag."""
    from collections import Counter

    by_subject = Counter(f["subject"] for f in failures)
    by_light = Counter(f["probe"].split("_P00")[1].split(".")[0] for f in failures)
    return {
        "errors": len(failures),
        "bad_frames": sum(f["bad_frame"] for f in failures),
        "by_subject": dict(by_subject.most_common()),
        "by_light": dict(by_light.most_common()),
        "by_predicted": dict(Counter(f["predicted"] for f in failures).most_common()),
    }


def _summary(result) -> str:
    lines = [
        f"Yale B: {result['subjects']} subjects, trained on subset 1, error rate (%) on subsets 2-5",
        f"{'method':<22}" + "".join(f"{s:>8}" for s in TEST_SUBSETS),
    ]
    for name in result["error_rate"]:
        er = result["error_rate"][name]
        lines.append(f"{name:<22}" + "".join(f"{100 * er[str(s)]:8.1f}" for s in TEST_SUBSETS))
    t = result["time_s"]
    lines.append(
        f"build {t['build_per_subject']:.2f} s/subject, classify {1e3 * t['classify_per_probe']:.1f} "
        f"ms/probe (cones_cast); {result['counts']['bad_frames_in_test']} .bad frames kept"
    )
    return "\n".join(lines)


def _write_report(out: Path, result, extras, n_worst, fit_kw):
    from facebooth._images import scalar_to_gray, write_png
    from facebooth._output import to_json
    from recognition import cone_projection

    cast, test, preds, _ = extras
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(to_json(result) + "\n")
    md = ["# Yale B protocol (trained on subset 1)", "", _table_md(result), ""]
    worst = result["failures"]["cones_cast"][:n_worst]
    src = result["error_sources"]
    top = ", ".join(f"{k} {v}" for k, v in list(src["by_subject"].items())[:6])
    lights = ", ".join(f"{k} {v}" for k, v in list(src["by_light"].items())[:6])
    md += [
        "## Where the cones_cast errors come from",
        "",
        f"{src['errors']} misclassified probes, {src['bad_frames']} of them frames flagged "
        "`.pgm.bad` (kept in the test sets, as in the literature).",
        f"By subject: {top or 'none'}.",
        f"By light: {lights or 'none'}.",
        "",
    ]
    md += [
        "## Worst probes of cones_cast",
        "",
        "Each row of `worst_cones_cast.png`: the probe, its nearest image in its own cone, its "
        "nearest image in the cone it was assigned to.",
        "",
        "| probe | subset | subject | predicted | .bad | d(own) | d(predicted) |",
        "|---|---|---|---|---|---|---|",
    ]
    tiles = []
    index = {name: i for i, name in enumerate(test.names)}
    for f in worst:
        md.append(
            f"| {f['probe']} | {f['subset']} | {f['subject']} | {f['predicted']} | "
            f"{'yes' if f['bad_frame'] else ''} | {f['distance_own']:.3f} | "
            f"{f['distance_predicted']:.3f} |"
        )
        i = index[f["probe"]]
        img = test.images[i]
        own, _, _ = cone_projection(cast[test.labels[i]], img, **fit_kw)
        other, _, _ = cone_projection(cast[preds["cones_cast"][i]], img, **fit_kw)
        hi = max(float(np.nanmax(img)), 1e-6)
        tiles.append(np.hstack([scalar_to_gray(a, lo=0, hi=hi) for a in (img, own, other)]))
    if tiles:
        write_png(out / "worst_cones_cast.png", np.vstack(tiles))
    (out / "report.md").write_text("\n".join(md) + "\n")


def _table_md(result) -> str:
    rows = ["| method | " + " | ".join(f"subset {s}" for s in TEST_SUBSETS) + " |"]
    rows.append("|---" * (len(TEST_SUBSETS) + 1) + "|")
    for name in result["error_rate"]:
        er = result["error_rate"][name]
        rows.append(
            f"| {name} | " + " | ".join(f"{100 * er[str(s)]:.1f}%" for s in TEST_SUBSETS) + " |"
        )
    return "\n".join(rows)


def run(args):
    from capture import load_yaleb

    if args.rays < 4:
        raise UsageError(f"--rays must be at least 4; got {args.rays}")
    if args.dims < 1:
        raise UsageError(f"--dims must be at least 1; got {args.dims}")
    if not args.height_scale > 0:
        raise UsageError(f"--height-scale must be positive; got {args.height_scale}")
    if not args.huber_threshold > 0:
        raise UsageError(f"--huber-threshold must be positive; got {args.huber_threshold}")
    if args.huber_iter < 0:
        raise UsageError(f"--huber-iter must be at least 0; got {args.huber_iter}")
    if args.shortlist is not None and args.shortlist < 1:
        raise UsageError(f"--shortlist must be at least 1; got {args.shortlist}")
    if min(args.size) < 8:
        raise UsageError(f"--size must be at least 8 x 8; got {args.size}")
    subjects = None
    if args.subjects:
        subjects = [int(s) if s.isdigit() else s for s in args.subjects]
    data = load_yaleb(_data_dir(args.data), subjects=subjects, size=tuple(args.size))
    if np.any(np.bincount(data.labels[data.subset == 1], minlength=len(data.subjects)) < 3):
        raise CommandError("every subject needs at least 3 subset-1 images for photometric stereo")
    with benchmark_environment():
        result, extras = evaluate(data, args)
    result["environment"] = describe_environment()
    if args.out is not None:
        fit_kw = {}
        if args.loss == "huber":
            fit_kw = dict(loss="huber", threshold=args.huber_threshold, n_iter=args.huber_iter)
        _write_report(args.out, result, extras, args.worst, fit_kw)
    emit(args, result, _summary(result))
