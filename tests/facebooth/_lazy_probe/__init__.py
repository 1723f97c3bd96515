"""A package with a lazy surface, for tests/facebooth/test_startup.py."""

from _checks._lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {"._heavy": ("function", "CONSTANT")})
