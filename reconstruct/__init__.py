"""Frames to geometry: example-based photometric stereo and surface integration.

Pure array-in/array-out code: no file or database access, no printing. Axis convention
everywhere: x to the image's right, y up, z toward the camera; the row index grows
downward, so y = -row.
"""

from reconstruct._accuracy import (
    align_height,
    angular_error,
    angular_error_stats,
    height_error_map,
    height_error_stats,
)
from reconstruct._baselines import photoface_normals, sphere_light_directions, woodham_normals
from reconstruct._booth_normals import BoothNormals, BoothNormalsError, booth_normals
from reconstruct._calibration_check import (
    CalibrationFigures,
    calibration_figures,
    checkerboard,
    circle_in_frame,
)
from reconstruct._depth import DistanceEstimate, estimate_distance
from reconstruct._ebps import (
    Calibration,
    EBPSResult,
    calibrate_sphere,
    default_dark_threshold,
    ebps_normals,
)
from reconstruct._flatbed import (
    FlatbedNormals,
    estimate_light_azimuth,
    flatbed_lights,
    flatbed_normals,
    integrability,
    mean_curvature,
)
from reconstruct._integrate import frankot_chellappa, integrate
from reconstruct._mask import WeightMask, weight_mask
from reconstruct._mesh import Mesh, height_to_mesh
from reconstruct._nearlight import NearLights
from reconstruct._photoface2010 import photoface2010
from reconstruct._reconstruction import Reconstruction
from reconstruct._shading import (
    evaluate_shading,
    fit_shading,
    monomial_basis,
    monomial_exponents,
    render_virtual_sphere,
)
from reconstruct._signature import SignatureTable, fibonacci_hemisphere
from reconstruct._sphere import SphereOutline, find_sphere, sphere_normals, sphere_sample_mask

__all__: list[str] = [
    "BoothNormals",
    "BoothNormalsError",
    "Calibration",
    "CalibrationFigures",
    "DistanceEstimate",
    "EBPSResult",
    "FlatbedNormals",
    "Mesh",
    "NearLights",
    "Reconstruction",
    "SignatureTable",
    "SphereOutline",
    "WeightMask",
    "align_height",
    "angular_error",
    "angular_error_stats",
    "booth_normals",
    "calibrate_sphere",
    "calibration_figures",
    "checkerboard",
    "circle_in_frame",
    "default_dark_threshold",
    "ebps_normals",
    "estimate_distance",
    "estimate_light_azimuth",
    "evaluate_shading",
    "fibonacci_hemisphere",
    "find_sphere",
    "fit_shading",
    "flatbed_lights",
    "flatbed_normals",
    "frankot_chellappa",
    "height_error_map",
    "height_error_stats",
    "height_to_mesh",
    "integrability",
    "integrate",
    "mean_curvature",
    "monomial_basis",
    "monomial_exponents",
    "photoface2010",
    "photoface_normals",
    "render_virtual_sphere",
    "sphere_light_directions",
    "sphere_normals",
    "sphere_sample_mask",
    "weight_mask",
    "woodham_normals",
]
