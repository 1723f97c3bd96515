"""The ``facebooth`` command.

Each booth subcommand is a module of :mod:`facebooth.cli` (the research commands are
:mod:`facebooth.bench` and :mod:`facebooth.evaluate`), each with ``register(subparsers)``,
which adds its parser and sets ``func`` (called with the parsed namespace, returns an
exit code or ``None``). Errors become one line on stderr: exit 2 for bad usage, 1 for
failures; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback

from facebooth import __version__
from facebooth._errors import CommandError, UsageError

# Order is the order of ``facebooth --help``.
COMMAND_MODULES = (
    "demo",
    "synth",
    "train",
    "enroll",
    "identify",
    "identify-image",
    "verify",
    "watch",
    "calibrate",
    "reconstruct",
    "gallery",
    "db",
    "flatbed",
    "bench",
    "eval",
)


# The research commands register themselves from their own packages.
_COMMAND_PACKAGES = {"bench": "facebooth.bench", "eval": "facebooth.evaluate"}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, as argparse does, but with our prefix
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="facebooth",
        description="3-D face capture by example-based photometric stereo, and recognition.",
    )
    parser.add_argument("--version", action="version", version=f"facebooth {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMAND_MODULES:
        module = importlib.import_module(
            _COMMAND_PACKAGES.get(name, f"facebooth.cli.{name.replace('-', '_')}")
        )
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        code = args.func(args)
    except UsageError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"facebooth {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"facebooth {args.command}: interrupted", file=sys.stderr)
        return 130
    except (CommandError, ValueError, OSError, KeyError, RuntimeError) as exc:
        if args.debug:
            traceback.print_exc()
        message = str(exc) if str(exc) else type(exc).__name__
        if isinstance(exc, KeyError):
            message = f"missing key {exc}"
        print(f"facebooth {args.command}: error: {message}", file=sys.stderr)
        return 1
    except Exception as exc:  # an unexpected bug: still one line unless --debug
        if args.debug:
            traceback.print_exc()
        print(
            f"facebooth {args.command}: internal error: {type(exc).__name__}: {exc} "
            "(rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1
    return 0 if code is None else int(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
