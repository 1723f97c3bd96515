"""Geometry to identity: alignment, descriptors, illumination cones, matchers, metrics.

Pure array-in/array-out code: no file or database access, no printing.
"""

__all__: list[str] = []
