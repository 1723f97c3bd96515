"""Geometry to identity: alignment, descriptors, illumination cones, matchers, metrics.

Pure array-in/array-out code: no file or database access, no printing.
"""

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

__all__: list[str] = [
    "Candidate",
    "ConfidenceInterval",
    "CosineMatcher",
    "DESCRIPTOR_VERSION",
    "EuclideanMatcher",
    "Identification",
    "NormalMapDescriptor",
    "OperatingPoint",
    "WithinScatterMatcher",
    "bootstrap_ci",
    "cmc",
    "det",
    "eer",
    "evaluate_scores",
    "fnir_at_fpir",
    "fnmr_at_fmr",
    "fta",
    "mated_ranks",
    "pair_scores",
    "roc",
    "threshold_at_fmr",
]
