"""Frames to geometry: example-based photometric stereo and surface integration.

Pure array-in/array-out code: no file or database access, no printing. Axis convention
everywhere: x to the image's right, y up, z toward the camera; the row index grows
downward, so y = -row.
"""

from _checks._lazy import lazy_exports

# Each private module is imported on the first use of one of its names (see _checks._lazy):
# a command pays for the modules it uses only.
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "._accuracy": (
            "align_height",
            "angular_error",
            "angular_error_stats",
            "height_error_map",
            "height_error_stats",
        ),
        "._baselines": ("photoface_normals", "sphere_light_directions", "woodham_normals"),
        "._booth_normals": ("BoothNormals", "BoothNormalsError", "booth_normals"),
        "._depth": ("DistanceEstimate", "estimate_distance"),
        "._ebps": (
            "Calibration",
            "EBPSResult",
            "calibrate_sphere",
            "default_dark_threshold",
            "ebps_normals",
        ),
        "._flatbed": (
            "FlatbedNormals",
            "estimate_light_azimuth",
            "flatbed_lights",
            "flatbed_normals",
            "integrability",
            "mean_curvature",
        ),
        "._integrate": ("frankot_chellappa", "integrate"),
        "._mask": ("WeightMask", "weight_mask"),
        "._mesh": ("Mesh", "height_to_mesh"),
        "._nearlight": ("NearLights",),
        "._photoface2010": ("photoface2010",),
        "._reconstruction": ("Reconstruction",),
        "._shading": (
            "evaluate_shading",
            "fit_shading",
            "monomial_basis",
            "monomial_exponents",
            "render_virtual_sphere",
        ),
        "._signature": ("SignatureTable", "fibonacci_hemisphere"),
        "._sphere": ("SphereOutline", "find_sphere", "sphere_normals", "sphere_sample_mask"),
    },
)
