"""facebooth: the application that wires capture, reconstruction, recognition and the gallery.

Layers: :mod:`facebooth.booth` (the booth as a Python API), :mod:`facebooth.outputs`
(writers of images, meshes, plots and reports), :mod:`facebooth.cli` (the ``facebooth``
command), :mod:`facebooth.bench` and :mod:`facebooth.evaluate` (the research commands).
"""

__all__ = ["__version__"]


def __getattr__(name: str):
    # The installed version, read when asked: importlib.metadata costs every start of the
    # command a few hundredths of a second, and only --version needs it.
    if name != "__version__":
        raise AttributeError(f"module 'facebooth' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        value = version("facebooth")
    except PackageNotFoundError:  # running from a source tree that was never installed
        value = "0.0.0+unknown"
    globals()["__version__"] = value
    return value
