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

__all__: list[str] = [
    "RegisteredScans",
    "SimulatedFlatbed",
    "find_checkerboard",
    "procrustes",
    "read_scan",
    "register_scans",
    "simulate_flatbed",
    "write_scan",
]
