"""Errors that the command line turns into one-line messages and exit codes."""


class UsageError(Exception):
    """The command was called wrongly (exit code 2)."""


class CommandError(Exception):
    """The command was called rightly but could not do its work (exit code 1)."""
