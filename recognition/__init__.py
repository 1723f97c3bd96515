"""Geometry to identity: alignment, descriptors, illumination cones, matchers, metrics.

Pure array-in/array-out code: no file or database access, no printing.
"""

from _checks._lazy import lazy_exports

# Each private module is imported on the first use of one of its names (see _checks._lazy):
# a command pays for the modules it uses only.
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "._align": ("AlignedFace", "align_face"),
        "._baselines2d": (
            "CorrelationClassifier",
            "EigenfacesClassifier",
            "LinearSubspaceClassifier",
        ),
        "._cones": (
            "ConeMatcher",
            "ConeTemplate",
            "cone_distance",
            "cone_projection",
            "cone_template",
            "cone_template_from_rays",
            "extreme_rays",
            "random_light_directions",
            "render_lamp_photos",
            "robust_cone_distance",
            "sphere_directions",
            "subspace_distance",
        ),
        "._descriptors": ("DESCRIPTOR_VERSION", "NormalMapDescriptor"),
        "._matchers": (
            "MATCHER_NAMES",
            "Candidate",
            "CosineMatcher",
            "EuclideanMatcher",
            "Identification",
            "WithinScatterMatcher",
            "fit_matchers",
            "make_matcher",
        ),
        "._metrics": (
            "ConfidenceInterval",
            "OperatingPoint",
            "bootstrap_ci",
            "check_disjoint_subjects",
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
        ),
        "._photo_pose": (
            "PhotoFit",
            "initial_pose",
            "photo_to_grid",
            "prepare_photo",
            "project_points",
        ),
        "._photometric": (
            "fit_albedo",
            "fit_gbr",
            "gbr",
            "height_normals",
            "integrability_transform",
            "photometric_stereo",
            "rank3_factorisation",
            "uncalibrated_photometric_stereo",
            "valid_pixels",
        ),
        "._shadows": ("cast_shadows", "render_point_light"),
        "._shape_prior": ("fill_harmonic", "fit_model_height", "model_height_basis", "scale_tilt"),
        "._yaleb_cones": (
            "build_cones",
            "lit_frames",
            "probe_translations",
            "shape_priors",
            "subject_surface",
            "yaleb_model_basis",
        ),
    },
)
