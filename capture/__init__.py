"""Frames in: frame sets, rigs, on-disk formats, capture processing, the synthetic booth."""

from capture._flatbed import (
    RegisteredScans,
    find_checkerboard,
    procrustes,
    read_scan,
    register_scans,
    write_scan,
)
from capture._flatbed_sim import SimulatedFlatbed, simulate_flatbed
from capture._yaleb import (
    YALEB_SUBSET_COUNTS,
    YaleBSet,
    load_yaleb,
    parse_yaleb_name,
    yaleb_light_direction,
    yaleb_subset,
)

__all__: list[str] = [
    "RegisteredScans",
    "SimulatedFlatbed",
    "YALEB_SUBSET_COUNTS",
    "YaleBSet",
    "find_checkerboard",
    "load_yaleb",
    "parse_yaleb_name",
    "procrustes",
    "read_scan",
    "register_scans",
    "simulate_flatbed",
    "write_scan",
    "yaleb_light_direction",
    "yaleb_subset",
]
