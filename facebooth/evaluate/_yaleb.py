"""``facebooth eval yaleb``: the Yale Face Database B protocol (illumination cones vs 2-D methods).

Train on subset 1 (7 images per subject, lights within 12 degrees of the camera axis),
test on subsets 2-5; error rates per subset for correlation, Eigenfaces (with and without
the first three components), the 3-D linear subspace, the exact cones with attached or cast
shadows, and the k-D subspace approximation of the cast-shadow cone. The cones are built
per subject from calibrated photometric stereo of the subset-1 images (light directions from
the file names; black frames whose strobe did not fire are left out of training) and a
Poisson-integrated height; by default that height is blended half-and-half with a shape
prior (``--shape-prior``: seven near-frontal lights leave the large-scale shape poorly
determined), itself half the gallery's median height and half the subject's height fitted by
a PCA face shape model, the Surrey Face Model (``--model-prior``, ``--face-model``). The
blended height is levelled from left to right (``--column-tilt``: its plane's column slope
removed, the left-right symmetry of a frontal face; the slope photometric stereo gives is
mostly the error of the light calibration). The rays use the normals of that height with
the albedo refitted (``--normals``), and a probe's distance to a cone is the robust Huber
NNLS distance with shot-noise weights and saturated pixels left out (``--loss``,
``--noise-floor``, ``--saturation``; the least-squares NNLS figures are reported too, as
``cones_attached_l2`` and ``cones_cast_l2``). The crops come aligned only to a few pixels
(one subject's images lie up to 9 pixels apart), so each probe is aligned to its nearest
cones by searching small translations made at the source resolution before resizing
(``--shift-search``, ``--shift-shortlist``). Frames flagged ``.pgm.bad`` stay in the test
sets, as in the literature.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from facebooth._command import add_json_flag, emit, progress
from facebooth._errors import CommandError, UsageError
from facebooth.bench._environment import benchmark_environment, describe_environment
from facebooth.evaluate._data import datasets_root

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
SHIFT_DEFAULT = 2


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
        default=1.0,
        help="height factor for the cast-shadow test (default 1.0: the blended height as it "
        "is; 0.6, which flattened the photometric-stereo height before the shape prior, "
        "lost to 1.0 in both folds of a subject-disjoint cross-validation)",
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
        "--shape-prior",
        type=float,
        default=0.5,
        help="weight of the gallery's median face height blended into each subject's "
        "integrated height (default 0.5; 0 for the subject's own height alone)",
    )
    p.add_argument(
        "--model-prior",
        type=float,
        default=0.5,
        help="weight of the subject's height fitted by the PCA face model in the shape prior, "
        "the rest being the gallery's median height (default 0.5, chosen by a subject-disjoint "
        "2-fold cross-validation; 0 for the median alone, without a face model)",
    )
    p.add_argument(
        "--model-reg",
        type=float,
        default=30.0,
        help="ridge weight of the face model fit: the height's noise variance in squared "
        "pixels, coefficients in standard deviations (default 30)",
    )
    p.add_argument(
        "--column-tilt",
        type=float,
        default=0.0,
        help="factor on the left-right (column) slope of the blended height's plane (default "
        "0: levelled, chosen over 0.5 and 1, which keeps the slope, by a subject-disjoint "
        "2-fold cross-validation)",
    )
    p.add_argument(
        "--face-model",
        type=Path,
        default=None,
        help="the Surrey Face Model folder or sfm_shape_3448.npz (default: sfm_face_model in "
        "the research data folder)",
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
        "--noise-floor",
        type=float,
        default=5.0,
        help="robust distance: weight residuals by shot noise, variance NOISE_FLOOR + signal "
        "in grey levels (default 5; 0 for unweighted)",
    )
    p.add_argument(
        "--saturation",
        type=float,
        default=240.0,
        help="robust distance: leave out probe pixels at or above this grey level "
        "(default 240; 0 keeps every pixel)",
    )
    p.add_argument(
        "--shortlist",
        type=int,
        default=None,
        help="robust distances only to the SHORTLIST cones nearest by least squares "
        "(default: to every cone; a shortlist of 5 loses a third of the gain)",
    )
    p.add_argument(
        "--shift-search",
        type=int,
        default=SHIFT_DEFAULT,
        help="align each probe to its nearest cones: search translations by this many pixels "
        "of the source images (168 x 192 crops) along rows and columns, a 3 x 3 grid made at "
        "that resolution before resizing, keeping the smallest distance (default "
        f"{SHIFT_DEFAULT}, chosen by subject-disjoint cross-validation; 0 for none)",
    )
    p.add_argument(
        "--shift-shortlist",
        type=int,
        default=3,
        help="cones searched over the translations: the probe's nearest untranslated (default 3)",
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


# The Surrey Face Model on the cropped Yale B (168 x 192 pixels): the model's origin (near the
# nose tip) at this (column, row) and this many pixels per millimetre, measured on the median
# photometric-stereo albedo of the 27 subjects (eye centres at rows 11, columns 8 and 33,
# mouth line at row 37 of the 42 x 48 grid) and confirmed by the fit residual of the median
# height, which is smallest there over a grid of +-10 % in scale and +-1.5 pixels in position.
_YALEB_MODEL_CENTER = (83.5, 95.5)
_YALEB_MODEL_SCALE = 1.536
_YALEB_SHAPE = (192, 168)


def _face_model_dir(arg):
    if arg is not None:
        return Path(arg)
    root = datasets_root()
    if root is None:
        raise UsageError(
            "no --face-model given and no research data folder found (set FACEBOOTH_DATA, "
            "or --model-prior 0 for the median shape prior alone)"
        )
    return root / "sfm_face_model"


def yaleb_model_basis(model, shape):
    """A PCA face model rendered onto a (resized) cropped Yale B grid.

    Parameters
    ----------
    model : capture.PcaFaceModel
        The shape model (mean, orthonormal basis, eigenvalues, triangles; millimetres).
    shape : (H, W)
        The grid the 192 x 168 crops were resized to.

    Returns
    -------
    mean_height, basis_height
        As :func:`recognition.model_height_basis` (pixel units of the grid).
    """
    from recognition import model_height_basis

    H, W = shape
    sy, sx = H / _YALEB_SHAPE[0], W / _YALEB_SHAPE[1]
    center = ((_YALEB_MODEL_CENTER[0] + 0.5) * sx - 0.5, (_YALEB_MODEL_CENTER[1] + 0.5) * sy - 0.5)
    return model_height_basis(
        model.mean,
        model.basis,
        model.eigenvalues,
        model.triangles,
        (H, W),
        scale=_YALEB_MODEL_SCALE * np.sqrt(sx * sy),
        center=center,
    )


def shape_priors(surfaces, *, model_basis=None, model_weight=0.0, reg=30.0):
    """Each subject's shape prior: the gallery's median height, blended with a model fit.

    With ``model_weight`` > 0 the prior of subject ``k`` is ``(1 - model_weight) * median +
    model_weight * fit_k``, where ``fit_k`` is the PCA face model (``model_basis``, as
    :func:`yaleb_model_basis` gives it) fitted to the subject's height with the plane left
    out (:func:`recognition.fit_model_height`), keeping the model's own tilt, and filled
    harmonically where the model does not reach. The median alone holds the population's
    shape including the bias photometric stereo shares across subjects; the fit holds the
    subject's own large-scale shape as a plausible face.

    Parameters
    ----------
    surfaces : list of dict
        :func:`subject_surface` results (only ``"height"`` is read).
    model_basis : (ndarray of shape (H, W), ndarray of shape (H, W, K)), optional
        The mean height and height basis of the face model; needed when ``model_weight`` > 0.
    model_weight : float
        Weight of the model fit in [0, 1].
    reg : float
        Ridge weight of the fit (see :func:`recognition.fit_model_height`).

    Returns
    -------
    list of ndarray of shape (H, W)
        One prior height per surface.
    """
    from recognition import fill_harmonic, fit_model_height

    median = np.median([sf["height"] for sf in surfaces], axis=0)
    if model_weight <= 0:
        return [median] * len(surfaces)
    mean_height, basis_height = model_basis
    out = []
    for sf in surfaces:
        fit, _ = fit_model_height(sf["height"], mean_height, basis_height, reg=reg)
        out.append((1.0 - model_weight) * median + model_weight * fill_harmonic(fit))
    return out


def _lit_frames(images):
    """Which training frames saw their light: mean above 5% of the subject's median mean.

    A few subset-1 frames of the data set are black (the strobe did not fire; they are
    flagged ``.bad``); as photometric-stereo input they would claim a shadow everywhere.
    """
    means = images.reshape(len(images), -1).mean(axis=1)
    return means > 0.05 * np.median(means)


def subject_surface(train, k):
    """Photometric stereo and Poisson integration of subject ``k``'s lit training frames.

    Returns the integrated height (median over the grid subtracted, so heights of several
    subjects can be combined), the raw photometric-stereo albedo and normals, and the lit
    frames and their lights.
    """
    import reconstruct
    from recognition import photometric_stereo

    sel = np.flatnonzero(train.labels == k)
    sel = sel[_lit_frames(train.images[sel])]
    if len(sel) < 3:
        raise CommandError(f"{train.subjects[k]} has fewer than 3 lit subset-1 frames")
    images, lights = train.images[sel], train.light_directions[sel]
    albedo, normals = photometric_stereo(images, lights)
    ok = np.all(np.isfinite(normals), axis=-1) & (normals[..., 2] > 0.05)
    if ok.mean() < 0.5:
        raise CommandError(
            f"photometric stereo of {train.subjects[k]} gave normals on only {ok.mean():.0%} "
            "of the pixels"
        )
    normals = np.where(ok[..., None], normals, np.array([0.0, 0.0, 1.0]))
    albedo = np.where(ok, albedo, 0.0)
    height = reconstruct.integrate(normals)
    return {
        "height": height - np.median(height),
        "albedo": albedo,
        "normals": normals,
        "images": images,
        "lights": lights,
    }


def build_cones(
    surf,
    *,
    rays,
    dims,
    height_scale,
    extra,
    shadows,
    surface="integrated",
    prior_height=None,
    prior_weight=0.0,
    column_tilt=1.0,
):
    """Cone template of one subject from its :func:`subject_surface`.

    With ``surface="integrated"`` the cone uses the normals of the integrated height (which
    are integrable, so the noise of seven near-frontal lights is smoothed away) and the
    albedo refitted to them; with ``"ps"`` the raw photometric-stereo normals and albedo.
    ``prior_weight`` > 0 (with ``"integrated"``) blends the height with ``prior_height``
    (the gallery's median face) first: ``(1 - w) * height + w * prior``. Lights within 12
    degrees of the camera axis fix the fine relief but hardly the large-scale shape (the
    depth of the nose against the forehead and cheeks, a tilt), which decides where the
    shadows of extreme lights fall; faces share that shape far more than their
    photometric-stereo estimates do. ``column_tilt`` (with ``"integrated"``) scales the
    left-right slope of that height's plane (:func:`recognition.scale_tilt`; 0 levels it,
    1 keeps it): under lights within 12 degrees of the camera axis the slope is mostly the
    error of the light calibration (missing one of the two 10-degree side lights shifts it
    by about 0.2 pixel per pixel), while a frontal face is left-right symmetric.
    """
    from recognition import cone_template, fit_albedo, height_normals, scale_tilt

    height, albedo, normals = surf["height"], surf["albedo"], surf["normals"]
    if surface == "integrated":
        if prior_weight > 0:
            height = (1.0 - prior_weight) * height + prior_weight * prior_height
        if column_tilt != 1.0:
            height = scale_tilt(height, column=column_tilt)
        normals = height_normals(height)
        albedo = fit_albedo(surf["images"], surf["lights"], normals)
        albedo = np.where(np.isfinite(albedo), albedo, 0.0)
    gens = surf["images"] if extra == "train" else None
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


def probe_translations(full, size, step):
    """The test probes (subsets 2-5) translated by ``step`` source pixels, then resized.

    Parameters
    ----------
    full : capture.YaleBSet
        The set at its source resolution.
    size : (H, W)
        The grid of the evaluation.
    step : int
        Translation in source pixels; the eight translations of the 3 x 3 grid
        ``{-step, 0, step}^2`` without the identity are made.

    Returns
    -------
    ndarray of shape (8, n_probes, H, W)
        For :meth:`recognition.ConeMatcher.distances`.
    """
    test = full.select(full.subset > 1)
    steps = (-step, 0, step)
    return np.stack(
        [test.resized(size, shift=(dy, dx)).images for dy in steps for dx in steps if dy or dx]
    )


def evaluate(data, args, face_model=None, translations=None):
    """Run the protocol on a loaded :class:`capture.YaleBSet`; return the result dict.

    ``face_model`` (a :class:`capture.PcaFaceModel`) is needed when ``args.model_prior`` > 0.
    ``translations`` (:func:`probe_translations`) are searched by the cone distances.
    """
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
    t0 = time.perf_counter()
    surfaces = [subject_surface(train, k) for k in range(n_subj)]
    prior_weight = args.shape_prior if args.normals == "integrated" else 0.0
    model_weight = args.model_prior if prior_weight > 0 else 0.0
    if model_weight > 0 and face_model is None:
        raise ValueError("args.model_prior > 0 needs a face_model (capture.PcaFaceModel)")
    basis = yaleb_model_basis(face_model, data.images.shape[1:]) if model_weight > 0 else None
    priors = shape_priors(
        surfaces, model_basis=basis, model_weight=model_weight, reg=args.model_reg
    )
    t_surfaces = time.perf_counter() - t0
    column_tilt = args.column_tilt if args.normals == "integrated" else 1.0
    opts = dict(
        rays=args.rays,
        height_scale=args.height_scale,
        extra=args.extra,
        surface=args.normals,
        prior_weight=prior_weight,
        column_tilt=column_tilt,
    )
    t0 = time.perf_counter()
    cast = [
        build_cones(sf, dims=args.dims, shadows="cast", prior_height=pr, **opts)
        for sf, pr in progress(
            zip(surfaces, priors, strict=True), total=n_subj, desc="cones (cast)"
        )
    ]
    build_per_subject = (time.perf_counter() - t0 + t_surfaces) / n_subj
    attached = [
        build_cones(sf, dims=args.dims, shadows="attached", prior_height=pr, **opts)
        for sf, pr in progress(
            zip(surfaces, priors, strict=True), total=n_subj, desc="cones (attached)"
        )
    ]
    n_unlit = int(np.sum(train.subset == 1)) - sum(len(sf["images"]) for sf in surfaces)
    labels = np.arange(n_subj)
    robust = dict(
        loss="huber",
        threshold=args.huber_threshold,
        shortlist=args.shortlist,
        n_iter=args.huber_iter,
        noise_floor=args.noise_floor if args.noise_floor > 0 else None,
        saturation=args.saturation if args.saturation > 0 else None,
    )
    runs = [
        ("cones_attached", attached, "cone", robust if args.loss == "huber" else {}),
        ("cones_cast", cast, "cone", robust if args.loss == "huber" else {}),
        ("cones_cast_subspace", cast, "subspace", {}),
    ]
    if args.loss == "huber":
        runs += [("cones_attached_l2", attached, "cone", {}), ("cones_cast_l2", cast, "cone", {})]
    for name, temps, method, kw in runs:
        m = ConeMatcher(method, shift_shortlist=args.shift_shortlist, **kw).fit(temps, labels)
        t0 = time.perf_counter()
        scores[name] = m.decision_function(test.images, translations)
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
            "shape_prior_weight": prior_weight,
            "model_prior_weight": model_weight,
            "model_reg": args.model_reg if model_weight > 0 else None,
            "column_tilt": column_tilt,
            "unlit_training_frames_dropped": n_unlit,
            "eigenfaces_components": n_eig,
            "surface": "calibrated photometric stereo of the lit subset-1 frames + "
            "reconstruct.integrate (Poisson)"
            + (
                f"; height blended (weight {prior_weight}) with a shape prior: the gallery's "
                f"median height"
                + (
                    f" and (weight {model_weight}) the subject's height fitted by the Surrey "
                    f"Face Model (ridge {args.model_reg:g}, plane left out)"
                    if model_weight > 0
                    else ""
                )
                + (
                    f"; that height's left-right plane slope times {column_tilt:g}"
                    if column_tilt != 1.0
                    else ""
                )
                + "; cone normals of that height, albedo refitted"
                if args.normals == "integrated"
                else "; cone normals from photometric stereo"
            ),
            "cone_distance": (
                f"Huber NNLS (threshold {args.huber_threshold} x 1.4826 MAD of the "
                f"least-squares residuals, {args.huber_iter} reweightings, "
                + _weighting(robust)
                + (
                    "every cone)"
                    if args.shortlist is None
                    else f"shortlist of {args.shortlist} by least squares)"
                )
                if args.loss == "huber"
                else "least-squares NNLS"
            ),
            "probe_alignment": (
                f"translations by {args.shift_search} pixels of the source images (3 x 3 "
                f"grid, made before resizing) searched for the {args.shift_shortlist} nearest "
                "cones of each probe, smallest distance kept"
                if translations is not None
                else "none: the crops as aligned by the data set"
            ),
            "bad_frames": "kept in the test sets, as in the literature",
        },
        "failures": failures,
        "error_sources": _error_sources(failures["cones_cast"]),
    }
    return result, (cast, test, preds, scores)


def _weighting(robust):
    parts = []
    if robust["noise_floor"] is not None:
        parts.append(f"shot-noise weights 1 / ({robust['noise_floor']:g} + (x + fit) / 2)")
    if robust["saturation"] is not None:
        parts.append(f"pixels >= {robust['saturation']:g} left out")
    return "".join(p + ", " for p in parts)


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
    from facebooth._command import to_json
    from facebooth.outputs._images import scalar_to_gray, write_png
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
        f"Probe alignment: {result['config']['probe_alignment']}; the images show the "
        "untranslated probe and its fits, the distances are those ranked.",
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
    if not 0 <= args.shape_prior < 1:
        raise UsageError(f"--shape-prior must be in [0, 1); got {args.shape_prior}")
    if not 0 <= args.model_prior <= 1:
        raise UsageError(f"--model-prior must be in [0, 1]; got {args.model_prior}")
    if not args.model_reg >= 0:
        raise UsageError(f"--model-reg must be at least 0; got {args.model_reg}")
    if not 0 <= args.column_tilt <= 1:
        raise UsageError(f"--column-tilt must be in [0, 1]; got {args.column_tilt}")
    if args.noise_floor < 0:
        raise UsageError(f"--noise-floor must be at least 0; got {args.noise_floor}")
    if args.saturation < 0:
        raise UsageError(f"--saturation must be at least 0; got {args.saturation}")
    if args.shortlist is not None and args.shortlist < 1:
        raise UsageError(f"--shortlist must be at least 1; got {args.shortlist}")
    if args.shift_search < 0:
        raise UsageError(f"--shift-search must be at least 0; got {args.shift_search}")
    if args.shift_shortlist < 1:
        raise UsageError(f"--shift-shortlist must be at least 1; got {args.shift_shortlist}")
    if min(args.size) < 8:
        raise UsageError(f"--size must be at least 8 x 8; got {args.size}")
    subjects = None
    if args.subjects:
        subjects = [int(s) if s.isdigit() else s for s in args.subjects]
    translations = None
    if args.shift_search > 0:
        full = load_yaleb(_data_dir(args.data), subjects=subjects)
        data = full.resized(tuple(args.size))
        translations = probe_translations(full, tuple(args.size), args.shift_search)
        del full
    else:
        data = load_yaleb(_data_dir(args.data), subjects=subjects, size=tuple(args.size))
    if np.any(np.bincount(data.labels[data.subset == 1], minlength=len(data.subjects)) < 3):
        raise CommandError("every subject needs at least 3 subset-1 images for photometric stereo")
    face_model = None
    if args.model_prior > 0 and args.shape_prior > 0 and args.normals == "integrated":
        from capture import PcaFaceModel

        try:
            face_model = PcaFaceModel(_face_model_dir(args.face_model))
        except FileNotFoundError as exc:
            raise UsageError(f"{exc}; give --face-model, or --model-prior 0") from None
    with benchmark_environment():
        result, extras = evaluate(data, args, face_model, translations)
    result["environment"] = describe_environment()
    if args.out is not None:
        fit_kw = {}
        if args.loss == "huber":
            fit_kw = dict(
                loss="huber",
                threshold=args.huber_threshold,
                n_iter=args.huber_iter,
                noise_floor=args.noise_floor if args.noise_floor > 0 else None,
                saturation=args.saturation if args.saturation > 0 else None,
            )
        _write_report(args.out, result, extras, args.worst, fit_kw)
    emit(args, result, _summary(result))
