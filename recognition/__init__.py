"""Geometry to identity: alignment, descriptors, illumination cones, matchers, metrics.

Pure array-in/array-out code: no file or database access, no printing.
"""

from recognition._align import AlignedFace, align_face
from recognition._baselines2d import (
    CorrelationClassifier,
    EigenfacesClassifier,
    LinearSubspaceClassifier,
)
from recognition._cones import (
    ConeMatcher,
    ConeTemplate,
    cone_distance,
    cone_projection,
    cone_template,
    cone_template_from_rays,
    extreme_rays,
    random_light_directions,
    render_lamp_photos,
    sphere_directions,
    subspace_distance,
)
from recognition._descriptors import DESCRIPTOR_VERSION, NormalMapDescriptor
from recognition._matchers import (
    Candidate,
    CosineMatcher,
    EuclideanMatcher,
    Identification,
    WithinScatterMatcher,
)
from recognition._metrics import (
    ConfidenceInterval,
    OperatingPoint,
    bootstrap_ci,
    cmc,
    det,
    eer,
    evaluate_scores,
    fnir_at_fpir,
    fnmr_at_fmr,
    fta,
    mated_ranks,
    pair_scores,
    roc,
    threshold_at_fmr,
)
from recognition._photometric import (
    fit_gbr,
    gbr,
    integrability_transform,
    photometric_stereo,
    rank3_factorisation,
    uncalibrated_photometric_stereo,
    valid_pixels,
)
from recognition._shadows import cast_shadows, render_point_light

__all__: list[str] = [
    "AlignedFace",
    "Candidate",
    "ConeMatcher",
    "ConeTemplate",
    "ConfidenceInterval",
    "CorrelationClassifier",
    "CosineMatcher",
    "DESCRIPTOR_VERSION",
    "EigenfacesClassifier",
    "EuclideanMatcher",
    "Identification",
    "LinearSubspaceClassifier",
    "NormalMapDescriptor",
    "OperatingPoint",
    "WithinScatterMatcher",
    "align_face",
    "bootstrap_ci",
    "cast_shadows",
    "cmc",
    "cone_distance",
    "cone_projection",
    "cone_template",
    "cone_template_from_rays",
    "det",
    "eer",
    "evaluate_scores",
    "extreme_rays",
    "fit_gbr",
    "fnir_at_fpir",
    "fnmr_at_fmr",
    "fta",
    "gbr",
    "integrability_transform",
    "mated_ranks",
    "pair_scores",
    "photometric_stereo",
    "random_light_directions",
    "rank3_factorisation",
    "render_lamp_photos",
    "render_point_light",
    "roc",
    "sphere_directions",
    "subspace_distance",
    "threshold_at_fmr",
    "uncalibrated_photometric_stereo",
    "valid_pixels",
]
