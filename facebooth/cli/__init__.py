"""The ``facebooth`` command: parse, call the booth API, print."""

from facebooth.cli._main import build_parser, main

__all__ = ["build_parser", "main"]
