"""facebooth: the application that wires capture, reconstruction, recognition and the gallery.

Layers: :mod:`facebooth.booth` (the booth as a Python API), :mod:`facebooth.outputs`
(writers of images, meshes, plots and reports), :mod:`facebooth.cli` (the ``facebooth``
command), :mod:`facebooth.bench` and :mod:`facebooth.evaluate` (the research commands).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facebooth")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
