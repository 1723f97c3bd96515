"""Frames in: frame sets, rigs, on-disk formats, capture processing, the synthetic booth.

Frame sets hold linear float32 frames (full scale 1.0) of shape (n_lights, H, W) in camera
axes: x to the image's right, y up, z toward the camera; rows go down.
"""

from capture._ambient import is_ambient_free, subtract_ambient
from capture._crop import Crop, apply_crop, crop_face
from capture._diligent import load_diligent
from capture._diligent_normals import (
    DiligentNormals,
    diligent_normal_objects,
    load_diligent_normals,
)
from capture._flatbed import (
    RegisteredScans,
    find_checkerboard,
    procrustes,
    read_scan,
    register_scans,
    write_scan,
)
from capture._flatbed_sim import SimulatedFlatbed, simulate_flatbed
from capture._frameset import FrameSet
from capture._imageheader import MAX_IMAGE_PIXELS
from capture._io import load_frameset, read_image, save_frameset
from capture._manifest import ManifestEntry, read_manifest, write_manifest
from capture._photo_crop import photo_crops
from capture._register import (
    Registration,
    apply_registration,
    flash_lit_mask,
    irradiance_gains,
    register_frames,
)
from capture._rig import DEFAULT_RIG_NAME, Rig, default_rig, load_rig, save_rig
from capture._seitz import PhotometricSet, load_seitz, read_seitz_lights, read_tga
from capture._synth import VARIATIONS, GroundTruth, SyntheticBooth, check_variation
from capture._synth_face import PcaFaceModel
from capture._truth_io import load_ground_truth, save_ground_truth
from capture._yaleb import (
    YALEB_SUBSET_COUNTS,
    YaleBSet,
    load_yaleb,
    parse_yaleb_name,
    yaleb_light_direction,
    yaleb_subset,
)

__all__ = [
    "check_variation",
    "Crop",
    "DEFAULT_RIG_NAME",
    "DiligentNormals",
    "FrameSet",
    "GroundTruth",
    "MAX_IMAGE_PIXELS",
    "ManifestEntry",
    "PcaFaceModel",
    "PhotometricSet",
    "RegisteredScans",
    "Registration",
    "Rig",
    "SimulatedFlatbed",
    "SyntheticBooth",
    "VARIATIONS",
    "YALEB_SUBSET_COUNTS",
    "YaleBSet",
    "apply_crop",
    "apply_registration",
    "crop_face",
    "default_rig",
    "diligent_normal_objects",
    "find_checkerboard",
    "flash_lit_mask",
    "irradiance_gains",
    "is_ambient_free",
    "load_diligent",
    "load_diligent_normals",
    "load_frameset",
    "load_ground_truth",
    "load_rig",
    "load_seitz",
    "load_yaleb",
    "parse_yaleb_name",
    "photo_crops",
    "procrustes",
    "read_image",
    "read_manifest",
    "read_scan",
    "read_seitz_lights",
    "read_tga",
    "register_frames",
    "register_scans",
    "save_frameset",
    "save_ground_truth",
    "save_rig",
    "simulate_flatbed",
    "subtract_ambient",
    "write_manifest",
    "write_scan",
    "yaleb_light_direction",
    "yaleb_subset",
]
