"""The Yale Face Database B protocol as a function of explicit settings (no argparse, no files).

:class:`YaleBProtocol` holds the settings with the defaults of ``facebooth eval yaleb``;
:func:`evaluate` runs it on a loaded :class:`capture.YaleBSet` and returns the result
dict that the command prints and :func:`facebooth.evaluate._yaleb_report.write_yaleb_report`
writes.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass

import numpy as np

TEST_SUBSETS = (2, 3, 4, 5)
SHIFT_DEFAULT = 2


@dataclass(frozen=True)
class YaleBProtocol:
    """Settings of the Yale B protocol (the options of ``facebooth eval yaleb``).

    Attributes
    ----------
    rays, dims : int
        Extreme rays per cone; dimension of the cone subspace.
    height_scale : float
        Height factor of the cast-shadow test.
    extra : {"train", "none"}
        Extra cone generators: the subject's real training images, or none.
    normals : {"integrated", "ps"}
        Cone normals of the integrated height (albedo refitted) or of photometric stereo.
    shape_prior, model_prior, model_reg, column_tilt : float
        Weight of the shape prior in the height; weight of the face-model fit in the
        prior; ridge weight of that fit; factor on the height's left-right plane slope.
        The three apply with ``normals="integrated"`` only.
    loss : {"huber", "l2"}
        Cone distance: robust Huber NNLS or least-squares NNLS.
    huber_threshold, huber_iter, noise_floor, saturation :
        The robust distance's threshold (robust spreads), reweightings, shot-noise floor
        (0: unweighted) and saturation grey level (0: every pixel kept).
    shortlist : int or None
        Robust distances only to the cones nearest by least squares (None: every cone).
    shift_search, shift_shortlist : int
        Probe translations searched (source pixels; 0: none) and the cones searched.
    eigenfaces : int
        Eigenface components.
    """

    rays: int = 80
    dims: int = 11
    height_scale: float = 1.0
    extra: str = "train"
    normals: str = "integrated"
    shape_prior: float = 0.5
    model_prior: float = 0.5
    model_reg: float = 30.0
    column_tilt: float = 0.0
    loss: str = "huber"
    huber_threshold: float = 0.5
    huber_iter: int = 2
    noise_floor: float = 5.0
    saturation: float = 240.0
    shortlist: int | None = None
    shift_search: int = SHIFT_DEFAULT
    shift_shortlist: int = 3
    eigenfaces: int = 20

    @property
    def prior_weight(self) -> float:
        """The shape prior's weight in use (none without integrated normals)."""
        return self.shape_prior if self.normals == "integrated" else 0.0

    @property
    def model_weight(self) -> float:
        """The face model's weight in the prior in use (none without a prior)."""
        return self.model_prior if self.prior_weight > 0 else 0.0

    @property
    def tilt_in_use(self) -> float:
        """The column-tilt factor in use (1, the slope kept, without integrated normals)."""
        return self.column_tilt if self.normals == "integrated" else 1.0

    def robust_options(self, *, shortlist: bool = True) -> dict:
        """Keywords of the robust cone distance (``shortlist`` False: without the shortlist)."""
        out = dict(loss="huber", threshold=self.huber_threshold)
        if shortlist:
            out["shortlist"] = self.shortlist
        out.update(
            n_iter=self.huber_iter,
            noise_floor=self.noise_floor if self.noise_floor > 0 else None,
            saturation=self.saturation if self.saturation > 0 else None,
        )
        return out

    def fit_options(self) -> dict:
        """Keywords of :func:`recognition.cone_projection` for the distance in use."""
        return self.robust_options(shortlist=False) if self.loss == "huber" else {}


def _no_progress(iterable, *, total=None, desc=None):
    return iterable


def _error_rates(pred, test):
    return {
        str(s): float(np.mean(pred[test.subset == s] != test.labels[test.subset == s]))
        for s in TEST_SUBSETS
    }


def _baseline_scores(train, test, n_eig):
    """Scores and predictions of the 2-D methods (correlation, Eigenfaces, 3-D subspace)."""
    from recognition import (
        CorrelationClassifier,
        EigenfacesClassifier,
        LinearSubspaceClassifier,
    )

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
    return preds, scores


def _surfaces(train, protocol, face_model, shape):
    """Each subject's :func:`recognition.subject_surface` and shape prior."""
    from recognition import shape_priors, subject_surface, yaleb_model_basis

    surfaces = []
    for k, name in enumerate(train.subjects):
        sel = np.flatnonzero(train.labels == k)
        surfaces.append(subject_surface(train.images[sel], train.light_directions[sel], name=name))
    model_weight = protocol.model_weight
    if model_weight > 0 and face_model is None:
        raise ValueError("protocol.model_prior > 0 needs a face_model (capture.PcaFaceModel)")
    basis = yaleb_model_basis(face_model, shape) if model_weight > 0 else None
    priors = shape_priors(
        surfaces, model_basis=basis, model_weight=model_weight, reg=protocol.model_reg
    )
    return surfaces, priors


def _cones(surfaces, priors, protocol, shadows, progress):
    from recognition import build_cones

    return [
        build_cones(
            sf,
            rays=protocol.rays,
            dims=protocol.dims,
            height_scale=protocol.height_scale,
            extra=protocol.extra,
            shadows=shadows,
            surface=protocol.normals,
            prior_height=pr,
            prior_weight=protocol.prior_weight,
            column_tilt=protocol.tilt_in_use,
        )
        for sf, pr in progress(
            zip(surfaces, priors, strict=True), total=len(surfaces), desc=f"cones ({shadows})"
        )
    ]


def _cone_scores(cast, attached, test, protocol, translations):
    """Scores and predictions of the cone methods; seconds per probe of ``cones_cast``."""
    from recognition import ConeMatcher

    labels = np.arange(len(cast))
    robust = protocol.robust_options() if protocol.loss == "huber" else {}
    runs = [
        ("cones_attached", attached, "cone", robust),
        ("cones_cast", cast, "cone", robust),
        ("cones_cast_subspace", cast, "subspace", {}),
    ]
    if protocol.loss == "huber":
        runs += [("cones_attached_l2", attached, "cone", {}), ("cones_cast_l2", cast, "cone", {})]
    preds, scores = {}, {}
    for name, temps, method, kw in runs:
        m = ConeMatcher(method, shift_shortlist=protocol.shift_shortlist, **kw).fit(temps, labels)
        t0 = time.perf_counter()
        scores[name] = m.decision_function(test.images, translations)
        if name == "cones_cast":
            per_probe = (time.perf_counter() - t0) / len(test.labels)
        preds[name] = labels[np.argmax(scores[name], axis=1)]
    return preds, scores, per_probe


def _failures(preds, scores, test, subjects):
    """The misclassified probes of each cone method, the most confidently wrong first."""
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
                "subject": subjects[test.labels[i]],
                "predicted": subjects[preds[name][i]],
                "bad_frame": bool(test.bad[i]),
                "distance_own": float(-own[i]),
                "distance_predicted": float(-s[i, preds[name][i]]),
            }
            for i in order
        ]
    return failures


def _error_sources(failures):
    """Counts of the misclassified probes by subject, by light and by the .bad flag."""
    by_subject = Counter(f["subject"] for f in failures)
    by_light = Counter(f["probe"].split("_P00")[1].split(".")[0] for f in failures)
    return {
        "errors": len(failures),
        "bad_frames": sum(f["bad_frame"] for f in failures),
        "by_subject": dict(by_subject.most_common()),
        "by_light": dict(by_light.most_common()),
        "by_predicted": dict(Counter(f["predicted"] for f in failures).most_common()),
    }


def _weighting(robust):
    parts = []
    if robust["noise_floor"] is not None:
        parts.append(f"shot-noise weights 1 / ({robust['noise_floor']:g} + (x + fit) / 2)")
    if robust["saturation"] is not None:
        parts.append(f"pixels >= {robust['saturation']:g} left out")
    return "".join(p + ", " for p in parts)


def _surface_text(p: YaleBProtocol) -> str:
    if p.normals != "integrated":
        return (
            "calibrated photometric stereo of the lit subset-1 frames + "
            "reconstruct.integrate (Poisson); cone normals from photometric stereo"
        )
    model = (
        f" and (weight {p.model_weight}) the subject's height fitted by the Surrey "
        f"Face Model (ridge {p.model_reg:g}, plane left out)"
        if p.model_weight > 0
        else ""
    )
    tilt = (
        f"; that height's left-right plane slope times {p.tilt_in_use:g}"
        if p.tilt_in_use != 1.0
        else ""
    )
    return (
        "calibrated photometric stereo of the lit subset-1 frames + "
        "reconstruct.integrate (Poisson)"
        f"; height blended (weight {p.prior_weight}) with a shape prior: the gallery's "
        f"median height" + model + tilt + "; cone normals of that height, albedo refitted"
    )


def _distance_text(p: YaleBProtocol) -> str:
    if p.loss != "huber":
        return "least-squares NNLS"
    cones = (
        "every cone)" if p.shortlist is None else f"shortlist of {p.shortlist} by least squares)"
    )
    return (
        f"Huber NNLS (threshold {p.huber_threshold} x 1.4826 MAD of the "
        f"least-squares residuals, {p.huber_iter} reweightings, "
        + _weighting(p.robust_options())
        + cones
    )


def _config(data, p: YaleBProtocol, n_unlit, n_eig, translated) -> dict:
    return {
        "image_size": list(data.images.shape[1:]),
        "rays": p.rays,
        "dims": p.dims,
        "height_scale": p.height_scale,
        "extra_generators": p.extra,
        "shape_prior_weight": p.prior_weight,
        "model_prior_weight": p.model_weight,
        "model_reg": p.model_reg if p.model_weight > 0 else None,
        "column_tilt": p.tilt_in_use,
        "unlit_training_frames_dropped": n_unlit,
        "eigenfaces_components": n_eig,
        "surface": _surface_text(p),
        "cone_distance": _distance_text(p),
        "probe_alignment": (
            f"translations by {p.shift_search} pixels of the source images (3 x 3 "
            f"grid, made before resizing) searched for the {p.shift_shortlist} nearest "
            "cones of each probe, smallest distance kept"
            if translated
            else "none: the crops as aligned by the data set"
        ),
        "bad_frames": "kept in the test sets, as in the literature",
    }


def evaluate(data, protocol=YaleBProtocol(), *, face_model=None, translations=None, progress=None):
    """Run the protocol on a loaded :class:`capture.YaleBSet`.

    Parameters
    ----------
    data : capture.YaleBSet
        Subset 1 trains, subsets 2-5 test.
    protocol : YaleBProtocol
    face_model : capture.PcaFaceModel, optional
        Needed when the protocol's face-model weight in use is positive.
    translations : ndarray of shape (8, n_probes, H, W), optional
        :func:`recognition.probe_translations`, searched by the cone distances.
    progress : callable, optional
        ``progress(iterable, total=, desc=)`` wrapping the per-subject loops (a bar).

    Returns
    -------
    result : dict
        Error rates per method and subset, timings, counts, the configuration in words,
        the failures of the cone methods and their sources.
    extras : tuple
        ``(cast cones, test set, predictions, scores)`` for the report's images.
    """
    progress = progress or _no_progress
    train = data.select(data.subset == 1)
    test = data.select(data.subset > 1)
    n_eig = max(1, min(int(protocol.eigenfaces), len(train.labels) - 4))
    preds, scores = _baseline_scores(train, test, n_eig)

    n_subj = len(data.subjects)
    t0 = time.perf_counter()
    surfaces, priors = _surfaces(train, protocol, face_model, data.images.shape[1:])
    t_surfaces = time.perf_counter() - t0
    t0 = time.perf_counter()
    cast = _cones(surfaces, priors, protocol, "cast", progress)
    build_per_subject = (time.perf_counter() - t0 + t_surfaces) / n_subj
    attached = _cones(surfaces, priors, protocol, "attached", progress)
    n_unlit = int(np.sum(train.subset == 1)) - sum(len(sf["images"]) for sf in surfaces)

    cone_preds, cone_scores, classify_per_probe = _cone_scores(
        cast, attached, test, protocol, translations
    )
    preds.update(cone_preds)
    scores.update(cone_scores)
    failures = _failures(preds, scores, test, data.subjects)
    counts = {
        str(s): int(np.sum(test.subset == s) if s > 1 else np.sum(train.subset == 1))
        for s in (1, *TEST_SUBSETS)
    }
    result = {
        "subjects": n_subj,
        "train_subset": 1,
        "error_rate": {name: _error_rates(preds[name], test) for name in preds},
        "time_s": {
            "build_per_subject": build_per_subject,
            "classify_per_probe": classify_per_probe,
        },
        "counts": {
            "images_per_subset": counts,
            "bad_frames_in_test": int(test.bad.sum()),
            "subject_names": list(data.subjects),
        },
        "config": _config(data, protocol, n_unlit, n_eig, translations is not None),
        "failures": failures,
        "error_sources": _error_sources(failures["cones_cast"]),
    }
    return result, (cast, test, preds, scores)
