"""The ``facebooth`` command.

Each booth subcommand is a module of :mod:`facebooth.cli` (the research commands are
:mod:`facebooth.bench` and :mod:`facebooth.evaluate`), each with ``register(subparsers)``,
which adds its parser and sets ``func`` (called with the parsed namespace, returns an
exit code or ``None``). Errors become one line on stderr: exit 2 for bad usage, 1 for
failures; ``--debug`` shows the traceback. ``identify`` and ``verify`` also exit with
their decision (3 no match, 4 failure to acquire: :mod:`facebooth._errors`). With ``--json`` the error is also printed on
stdout as one JSON object ``{"error": MESSAGE, "exit_code": N}``, so that a caller
reading JSON always gets JSON.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import traceback

from facebooth._errors import CommandError, UsageError
from facebooth.cli._db import key_notices

# Order is the order of ``facebooth --help``.
COMMAND_MODULES = (
    "demo",
    "synth",
    "train",
    "model",
    "enroll",
    "identify",
    "identify-image",
    "verify",
    "watch",
    "outbox",
    "calibrate",
    "reconstruct",
    "gallery",
    "db",
    "doctor",
    "encryption",
    "serve",
    "keys",
    "flatbed",
    "bench",
    "eval",
)


# The research commands register themselves from their own packages.
_COMMAND_PACKAGES = {"bench": "facebooth.bench", "eval": "facebooth.evaluate"}


class _UsageExit(SystemExit):
    """argparse's exit 2 on bad usage, with the one-line message it printed."""

    def __init__(self, message: str):
        super().__init__(2)
        self.message = message


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as argparse does, but with our prefix
        line = f"{self.prog}: error: {message}"
        print(line, file=sys.stderr)
        raise _UsageExit(line)


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked (see facebooth.__getattr__)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, **kwargs):
        super().__init__(option_strings, dest=dest, default=argparse.SUPPRESS, nargs=0, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from facebooth import __version__

        print(f"facebooth {__version__}")
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="facebooth",
        description="3-D face capture by example-based photometric stereo, and recognition.",
    )
    parser.add_argument("--version", action=_Version, help="show the version and exit")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        module = importlib.import_module(
            _COMMAND_PACKAGES.get(name, f"facebooth.cli.{name.replace('-', '_')}")
        )
        module.register(sub)
    return parser


def _json_error(message: str, code: int) -> None:
    print(json.dumps({"error": message, "exit_code": code}), flush=True)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except _UsageExit as exc:
        if "--json" in argv:
            _json_error(exc.message, 2)
        raise
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    # What a command writes (galleries, stored captures, reconstructions, reports, key
    # files) may hold biometric data: only its owner may read it (files 0600, folders
    # 0700), whatever the caller's umask. Restored afterwards for callers in-process.
    previous_umask = os.umask(0o077)
    try:
        # A gallery created by any command says once, in one line, where its key file is.
        with key_notices():
            code = args.func(args)
    except KeyboardInterrupt:
        return _fail(args, "interrupted", "interrupted", 130)
    except Exception as exc:
        if args.debug:
            traceback.print_exc()
        return _fail(args, *_error_message(exc))
    finally:
        os.umask(previous_umask)
    return 0 if code is None else int(code)


def _error_message(exc: Exception) -> tuple[str, str, int]:
    """What the line says of a command's error (kind, message) and the exit code."""
    if isinstance(exc, UsageError):
        return "error", str(exc), 2
    if isinstance(exc, KeyError):
        return "error", f"missing key {exc}", 1
    if isinstance(exc, CommandError | ValueError | OSError | RuntimeError):
        return "error", str(exc) if str(exc) else type(exc).__name__, 1
    # an unexpected bug: still one line unless --debug
    detail = f"{type(exc).__name__}: {exc} (rerun with --debug for the traceback)"
    return "internal error", detail, 1


def _fail(args, kind: str, message: str, code: int) -> int:
    """One line on stderr (and the JSON error object with ``--json``); the exit code."""
    line = f"facebooth {args.command}: {kind}" + ("" if kind == message else f": {message}")
    print(line, file=sys.stderr)
    if getattr(args, "json", False):
        _json_error(message, code)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
