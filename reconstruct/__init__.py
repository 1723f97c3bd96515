"""Frames to geometry: example-based photometric stereo and surface integration.

Pure array-in/array-out code: no file or database access, no printing. Axis convention
everywhere: x to the image's right, y up, z toward the camera; the row index grows
downward, so y = -row.
"""

__all__: list[str] = []
