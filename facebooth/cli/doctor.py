"""``facebooth doctor``: what the gallery has and lacks before the booth can decide.

One line per check, ``OK``, ``MISSING`` or ``WARN``: the schema revision against this
facebooth's, the master key (where it is, that it is the gallery's), the rig's active
calibration (with its fit residuals) and the other rigs', the active descriptor and
matcher models (when, fitted on how many people), the threshold and its support (the
false-match rate it was set for, the number of non-mated comparisons and the interval
behind it), the enrolled subjects and templates of an earlier descriptor, and with
``--outbox DIR`` the results waiting there. A line that is not ``OK`` names the command
to run next. The gallery is only read: nothing is created, upgraded or written.
"""

from __future__ import annotations

from capture import DEFAULT_RIG_NAME
from facebooth._command import add_command, add_json_flag, emit
from facebooth._errors import EXIT_FAILURE
from facebooth.cli._db import add_db_flag


def register(subparsers) -> None:
    p = add_command(subparsers, "doctor", run, "what the gallery has and lacks", __doc__)
    p.epilog = (
        f"exit codes: 0 the booth can identify; {EXIT_FAILURE} something it needs is missing "
        "(the MISSING lines say what to run); 2 bad usage."
    )
    add_db_flag(p)
    p.add_argument(
        "--rig",
        default=DEFAULT_RIG_NAME,
        help=f"the booth's rig, whose calibration is checked (default {DEFAULT_RIG_NAME})",
    )
    p.add_argument(
        "--outbox",
        metavar="DIR",
        default=None,
        help="also count the results kept in this outbox folder (see 'facebooth outbox')",
    )
    add_json_flag(p)


def run(args) -> int:
    from facebooth.booth._doctor import diagnose

    diagnosis = diagnose(args.db, rig=args.rig, outbox=args.outbox)
    code = 0 if diagnosis.can_identify else EXIT_FAILURE
    lines = [f"gallery {diagnosis.url}"]
    for c in diagnosis.checks:
        line = f"{c.status:<8} {c.name}: {c.detail}"
        lines.append(line + (f"; run `{c.todo}`" if c.todo else ""))
    lines.append(
        "the booth can identify" if code == 0 else "the booth cannot identify yet (see MISSING)"
    )
    emit(args, {**diagnosis.to_dict(), "exit_code": code}, "\n".join(lines))
    return code
