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

from dataclasses import fields
from pathlib import Path

import numpy as np

from facebooth._command import emit, float_in, int_in, progress
from facebooth._errors import CommandError, UsageError
from facebooth.bench._args import add_data, add_out, add_parser
from facebooth.bench._environment import benchmark_environment, describe_environment
from facebooth.evaluate._data import dataset_dir, datasets_root
from facebooth.evaluate._yaleb_protocol import (
    SHIFT_DEFAULT,
    TEST_SUBSETS,
    YaleBProtocol,
    evaluate,
)
from facebooth.evaluate._yaleb_report import write_yaleb_report

_DEFAULTS = YaleBProtocol()


# The options that set a field of YaleBProtocol: field -> (type or choices, help). The flag
# is the field's name with dashes, the default the protocol's own.
_PROTOCOL_OPTIONS = {
    "rays": (int_in(4), "extreme rays per cone (default 80)"),
    "dims": (int_in(1), "dimension of the cone subspace (default 11)"),
    "height_scale": (
        float_in(0, lo_open=True),
        "height factor for the cast-shadow test (default 1.0: the blended height as it "
        "is; 0.6, which flattened the photometric-stereo height before the shape prior, "
        "lost to 1.0 in both folds of a subject-disjoint cross-validation)",
    ),
    "extra": (
        ("none", "train"),
        "extra cone generators: the subject's real training images (default) or none",
    ),
    "normals": (
        ("integrated", "ps"),
        "cone normals: of the integrated height, albedo refitted (default), or the raw "
        "photometric-stereo normals",
    ),
    # the shape prior blended into each subject's height
    "shape_prior": (
        float_in(0, 1, hi_open=True),
        "weight of the gallery's median face height blended into each subject's "
        "integrated height (default 0.5; 0 for the subject's own height alone)",
    ),
    "model_prior": (
        float_in(0, 1),
        "weight of the subject's height fitted by the PCA face model in the shape prior, "
        "the rest being the gallery's median height (default 0.5, chosen by a subject-disjoint "
        "2-fold cross-validation; 0 for the median alone, without a face model)",
    ),
    "model_reg": (
        float_in(0),
        "ridge weight of the face model fit: the height's noise variance in squared "
        "pixels, coefficients in standard deviations (default 30)",
    ),
    "column_tilt": (
        float_in(0, 1),
        "factor on the left-right (column) slope of the blended height's plane (default "
        "0: levelled, chosen over 0.5 and 1, which keeps the slope, by a subject-disjoint "
        "2-fold cross-validation)",
    ),
    # the cone distance (robust or least squares) and the probes' translation search
    "loss": (("huber", "l2"), "cone distance: robust Huber NNLS (default) or least-squares NNLS"),
    "huber_threshold": (
        float_in(0, lo_open=True),
        "Huber threshold in units of the robust spread (1.4826 MAD) of the least-squares "
        "residuals (default 0.5)",
    ),
    "huber_iter": (int_in(0), "Huber reweighting iterations (default 2)"),
    "noise_floor": (
        float_in(0),
        "robust distance: weight residuals by shot noise, variance NOISE_FLOOR + signal "
        "in grey levels (default 5; 0 for unweighted)",
    ),
    "saturation": (
        float_in(0),
        "robust distance: leave out probe pixels at or above this grey level "
        "(default 240; 0 keeps every pixel)",
    ),
    "shortlist": (
        int_in(1),
        "robust distances only to the SHORTLIST cones nearest by least squares "
        "(default: to every cone; a shortlist of 5 loses a third of the gain)",
    ),
    "shift_search": (
        int_in(0),
        "align each probe to its nearest cones: search translations by this many pixels "
        "of the source images (168 x 192 crops) along rows and columns, a 3 x 3 grid made at "
        "that resolution before resizing, keeping the smallest distance (default "
        f"{SHIFT_DEFAULT}, chosen by subject-disjoint cross-validation; 0 for none)",
    ),
    "shift_shortlist": (
        int_in(1),
        "cones searched over the translations: the probe's nearest untranslated (default 3)",
    ),
    "eigenfaces": (int, "Eigenface components (20)"),
}


def _add_protocol_options(p, *names: str) -> None:
    """Add the options of these :class:`YaleBProtocol` fields, in this order."""
    for name in names:
        kind, help = _PROTOCOL_OPTIONS[name]
        flag = "--" + name.replace("_", "-")
        default = getattr(_DEFAULTS, name)
        if isinstance(kind, tuple):
            p.add_argument(flag, choices=kind, default=default, help=help)
        else:
            p.add_argument(flag, type=kind, default=default, help=help)


def register(subparsers) -> None:
    p = add_parser(
        subparsers,
        "yaleb",
        run,
        "Yale B protocol: train on subset 1, error rates on subsets 2-5",
        __doc__,
    )
    add_data(p, "the cropped Yale B folder")
    add_out(p, "write report.md, results.json, PNGs")
    p.add_argument("--subjects", nargs="+", default=None, help="subject names or numbers")
    _add_protocol_options(p, "rays", "dims")
    p.add_argument(
        "--size", type=int_in(8), nargs=2, default=(48, 42), metavar=("H", "W"), help="image grid"
    )
    _add_protocol_options(
        p,
        "height_scale",
        "extra",
        "normals",
        "shape_prior",
        "model_prior",
        "model_reg",
        "column_tilt",
    )
    p.add_argument(
        "--face-model",
        type=Path,
        default=None,
        help="the Surrey Face Model folder or sfm_shape_3448.npz (default: sfm_face_model in "
        "the research data folder)",
    )
    _add_protocol_options(
        p,
        "loss",
        "huber_threshold",
        "huber_iter",
        "noise_floor",
        "saturation",
        "shortlist",
        "shift_search",
        "shift_shortlist",
        "eigenfaces",
    )
    p.add_argument("--worst", type=int, default=12, help="worst probes to show (12)")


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


def protocol_from_args(args) -> YaleBProtocol:
    """The :class:`YaleBProtocol` of parsed ``eval yaleb`` options."""
    return YaleBProtocol(**{f.name: getattr(args, f.name) for f in fields(YaleBProtocol)})


def _load(args, protocol):
    """The Yale B set at ``--size`` and, with a shift search, its translated probes."""
    from capture import load_yaleb
    from recognition import probe_translations

    subjects = None
    if args.subjects:
        subjects = [int(s) if s.isdigit() else s for s in args.subjects]
    folder = dataset_dir(args.data, "yaleb_cropped")
    size = tuple(args.size)
    translations = None
    if protocol.shift_search > 0:
        full = load_yaleb(folder, subjects=subjects)
        data = full.resized(size)
        translations = probe_translations(full, size, protocol.shift_search)
        del full
    else:
        data = load_yaleb(folder, subjects=subjects, size=size)
    if np.any(np.bincount(data.labels[data.subset == 1], minlength=len(data.subjects)) < 3):
        raise CommandError("every subject needs at least 3 subset-1 images for photometric stereo")
    return data, translations


def _face_model(args, protocol):
    if protocol.model_weight <= 0:
        return None
    from capture import PcaFaceModel

    try:
        return PcaFaceModel(_face_model_dir(args.face_model))
    except FileNotFoundError as exc:
        raise UsageError(f"{exc}; give --face-model, or --model-prior 0") from None


def run(args):
    protocol = protocol_from_args(args)
    data, translations = _load(args, protocol)
    face_model = _face_model(args, protocol)
    with benchmark_environment():
        result, extras = evaluate(
            data, protocol, face_model=face_model, translations=translations, progress=progress
        )
    result["environment"] = describe_environment()
    if args.out is not None:
        write_yaleb_report(args.out, result, extras, args.worst, protocol.fit_options())
    emit(args, result, _summary(result))
