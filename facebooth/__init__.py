"""facebooth: the application that wires capture, reconstruction, recognition and the gallery.

The command line lives in :mod:`facebooth._cli`; each subcommand in
:mod:`facebooth.commands`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facebooth")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
