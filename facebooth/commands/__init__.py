"""Subcommands of the ``facebooth`` command, one module each (see :mod:`facebooth._cli`)."""
