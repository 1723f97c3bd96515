"""Frames in: frame sets, rigs, on-disk formats, capture processing, the synthetic booth.

Frame sets hold linear float32 frames (full scale 1.0) of shape (n_lights, H, W) in camera
axes: x to the image's right, y up, z toward the camera; rows go down.
"""

from _checks._lazy import lazy_exports

# Each private module is imported on the first use of one of its names (see _checks._lazy):
# a command pays for the modules it uses only.
__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "._ambient": ("is_ambient_free", "subtract_ambient"),
        "._crop": ("Crop", "apply_crop", "crop_face"),
        "._diligent": ("load_diligent",),
        "._diligent_normals": (
            "DiligentNormals",
            "diligent_normal_objects",
            "load_diligent_normals",
        ),
        "._flatbed": (
            "RegisteredScans",
            "find_checkerboard",
            "procrustes",
            "read_scan",
            "register_scans",
            "write_scan",
        ),
        "._flatbed_sim": ("SimulatedFlatbed", "simulate_flatbed"),
        "._frameset": ("FrameSet",),
        "._imageheader": ("MAX_IMAGE_PIXELS",),
        "._io": ("load_frameset", "read_image", "save_frameset"),
        "._manifest": ("ManifestEntry", "read_manifest", "write_manifest"),
        "._photo_crop": ("photo_crops",),
        "._register": (
            "Registration",
            "apply_registration",
            "flash_lit_mask",
            "irradiance_gains",
            "register_frames",
        ),
        "._rig": ("DEFAULT_RIG_NAME", "Rig", "default_rig", "load_rig", "save_rig"),
        "._seitz": ("PhotometricSet", "load_seitz", "read_seitz_lights", "read_tga"),
        "._synth": ("GroundTruth", "SyntheticBooth", "VARIATIONS", "check_variation"),
        "._synth_face": ("PcaFaceModel",),
        "._truth_io": ("load_ground_truth", "save_ground_truth"),
        "._yaleb": (
            "YALEB_SUBSET_COUNTS",
            "YaleBSet",
            "load_yaleb",
            "parse_yaleb_name",
            "yaleb_light_direction",
            "yaleb_subset",
        ),
    },
)
