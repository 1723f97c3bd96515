"""Errors that the command line turns into one-line messages and exit codes."""


class UsageError(Exception):
    """The command was called wrongly (exit code 2)."""


class CommandError(Exception):
    """The command was called rightly but could not do its work (exit code 1)."""


# Exit codes of the decisions of ``identify`` and ``verify``, beside 1 (failure) and 2
# (usage, argparse's). 3 and 4 are free in Python's and argparse's conventions (1 is an
# uncaught exception, 2 a usage error, 130 an interrupt), so a script at a door can tell a
# stranger from a walker to ask for another pass from a broken booth.
EXIT_MATCH = 0
"""``identify``: a known walker; ``verify``: the claim accepted."""
EXIT_FAILURE = 1
"""The command could not do its work (also: a decision the gallery could not store)."""
EXIT_USAGE = 2
"""The command was called wrongly."""
EXIT_NO_MATCH = 3
"""``identify``: an unknown walker; ``verify``: the claim rejected."""
EXIT_FAILURE_TO_ACQUIRE = 4
"""The capture was refused (too dark, no face, too little reliable surface): walk again."""

DECISION_EXIT_CODES = {
    "known": EXIT_MATCH,
    "accept": EXIT_MATCH,
    "unknown": EXIT_NO_MATCH,
    "reject": EXIT_NO_MATCH,
}
"""The exit code of each decision of ``identify`` and ``verify``."""

FAILURE_TO_ACQUIRE = "failure_to_acquire"
"""The decision reported (``--json``) when the capture was refused."""


def decision_exit_codes_text(match: str, no_match: str) -> str:
    """The exit codes of a deciding command, for its ``--help``."""
    return (
        f"exit codes: {EXIT_MATCH} {match}; {EXIT_NO_MATCH} {no_match}; "
        f"{EXIT_FAILURE_TO_ACQUIRE} failure to acquire (the capture was refused: walk again); "
        f"{EXIT_FAILURE} failure (also a result the gallery could not store, kept in the "
        f"outbox); {EXIT_USAGE} bad usage. With --json the decision and the exit code are "
        "in the printed object."
    )
