"""Lazy public surfaces for the packages' ``__init__`` files (PEP 562, Scientific Python SPEC 1).

A package names, per private module, the names it makes public; each module is imported
the first time one of its names is used. The command line parses its options with a
name or two of ``capture`` (the default rig) and ``facebooth.booth`` (the outbox folder);
importing either whole loads OpenCV, SciPy, numba and the whole pipeline, seconds that
``facebooth --help`` need not pay. It lives in the bottom package so that every package
can use it.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping


def lazy_exports(
    package: str, exports: Mapping[str, tuple[str, ...]]
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """The ``__getattr__``, ``__dir__`` and ``__all__`` of the package ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    exports : mapping of str to tuple of str
        Private module (relative to the package, e.g. ``"._io"``) to the public names it
        defines.

    Returns
    -------
    getattr, dir : callable
        For the package's ``__getattr__`` (imports the name's module on first use, then
        keeps the value as a plain attribute of the package) and ``__dir__``.
    all : list of str
        The sorted public names, for ``__all__``.

    Raises
    ------
    ValueError
        When two modules export the same name.
    """
    where: dict[str, str] = {}
    for module, names in exports.items():
        for name in names:
            if name in where:
                raise ValueError(
                    f"exports of {package}: {name!r} expected once; "
                    f"got it from {where[name]} and {module}"
                )
            where[name] = module

    def __getattr__(name: str):
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        setattr(sys.modules[package], name, value)  # later uses skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(vars(sys.modules[package])) | set(where))

    return __getattr__, __dir__, sorted(where)
