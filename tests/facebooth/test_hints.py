"""Every command and option that a message, a hint or a ``--help`` text names exists.

The source's string constants (f-strings with their fields as ``{}``) are read with
:mod:`ast`; each quoted ``facebooth COMMAND ... --option`` in them must name a command of
the real parser (``facebooth.cli._main.build_parser``) and options of that command, and
each ``use --option`` / ``pass --option`` / ``with --option`` hint an option that some
command has; no hint asks to ``pass keyword=value`` (the command line has no keywords). A planted bad hint shows that the check can fail.
"""

from __future__ import annotations

import argparse
import ast
import re
from pathlib import Path

import pytest

from facebooth.cli._main import build_parser

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("facebooth", "gallery_db", "capture", "_checks", "recognition", "reconstruct")

# A command quoted in a text: `facebooth ...`, 'facebooth ...', "facebooth ...".
_QUOTED = re.compile(r"(?P<q>[`'\"])facebooth (?P<cmd>[^`'\"\n]+?)(?P=q)")
# A text that is a command itself (a hint built apart from its sentence), or one in brackets.
_BARE = re.compile(r"(?:^|\()facebooth (?P<cmd>[a-z][^()\n`'\"]*)")
# A Python keyword in a hint: the user of the command line cannot pass it.
_KEYWORD = re.compile(r"\bpass\s+(?P<kw>[a-z_]+=\w+)")
# An option in a hint addressed to the command line's user.
_HINT = re.compile(r"\b(?:use|pass|with|give|add|rerun with|see)\s+(?P<opt>--[a-z][a-z0-9-]*)")


def _strings(tree) -> list[tuple[int, str]]:
    """``(line, text)`` of every string constant and f-string (fields as ``{}``)."""
    found, inside_fstring = [], set()
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            parts = []
            for value in node.values:
                if isinstance(value, ast.Constant) and isinstance(value.value, str):
                    parts.append(value.value)
                    inside_fstring.add(id(value))
                else:
                    parts.append("{}")
            found.append((node.lineno, "".join(parts)))
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in inside_fstring
        ):
            found.append((node.lineno, node.value))
    return found


def source_texts(root: Path = ROOT, packages=PACKAGES):
    """``(where, text)`` of every string in the packages' modules (migrations excepted)."""
    for package in packages:
        for path in sorted((root / package).rglob("*.py")):
            if "migrations" in path.parts:
                continue
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for line, text in _strings(tree):
                yield f"{path.relative_to(root)}:{line}", text


def _subcommands(parser: argparse.ArgumentParser) -> dict:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions for s in a.option_strings}


def _all_options(parser: argparse.ArgumentParser) -> set[str]:
    found = _options(parser)
    for sub in _subcommands(parser).values():
        found |= _all_options(sub)
    return found


def check_command(parser, words: str) -> str | None:
    """Why ``facebooth WORDS`` names no real command or option, or None when it does."""
    current, path = parser, ["facebooth"]
    for raw in words.replace("|", " ").split():
        token = raw.rstrip(".,;:)")
        if token.startswith("-"):
            option = token.split("=", 1)[0]
            if option not in _options(current):
                return f"{' '.join(path)} has no option {option}"
        else:
            subs = _subcommands(current)
            if subs and token in subs:
                current = subs[token]
                path.append(token)
            elif subs and re.fullmatch(r"[a-z][a-z-]*", token):
                what = "command" if path == ["facebooth"] else "action"
                return f"{' '.join(path)} has no {what} {token!r}"
            # else a value (FRAMESET, ID, {}, a path)
        if raw.endswith((":", ";")):  # the command ends, the sentence goes on
            return None
    return None


def bad_hints(parser, texts) -> list[str]:
    """Every command or option named in ``texts`` that the parser does not have."""
    every_option = _all_options(parser)
    problems = []
    for where, text in texts:
        for m in [*_QUOTED.finditer(text), *_BARE.finditer(text)]:
            why = check_command(parser, m["cmd"])
            if why:
                problems.append(f"{where}: {m.group(0)}: {why}")
        for m in _KEYWORD.finditer(text):
            problems.append(f"{where}: {m.group(0)!r}: a Python keyword, not an option")
        for m in _HINT.finditer(text):
            if m["opt"] not in every_option:
                problems.append(f"{where}: {m.group(0)!r}: no command has {m['opt']}")
    return problems


@pytest.fixture(scope="module")
def parser():
    return build_parser()


def test_every_hint_names_a_real_command_and_option(parser):
    texts = list(source_texts())
    assert len(texts) > 1000  # the packages were read
    assert bad_hints(parser, texts) == []


@pytest.mark.parametrize(
    "planted",
    [
        "run `facebooth train --manifest FILE --train` first",  # no such option of train
        "run `facebooth gallery forget 3`",  # no such action of gallery
        "run 'facebooth calibrat SPHERE --store'",  # no such command
        "enrol with --train",  # no command has --train
        "facebooth train --manifest FILE --train",  # a hint built apart from its sentence
        "{} already holds a calibration (pass overwrite=True)",  # a Python keyword
    ],
)
def test_a_planted_bad_hint_is_caught(parser, planted):
    assert len(bad_hints(parser, [("planted.py:1", planted)])) == 1


@pytest.mark.parametrize(
    "good",
    [
        "run `facebooth db upgrade --db {}`",
        'run "facebooth calibrate SPHERE_FRAMESET --rig RIG --store --db {}"',
        "use --add to add captures",
    ],
)
def test_real_hints_pass(parser, good):
    assert bad_hints(parser, [("good.py:1", good)]) == []


def test_the_readme_shell_commands_are_real(parser):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```sh\n(.*?)```", readme, flags=re.S)
    lines = [
        line.split(";")[0].strip()
        for block in blocks
        for line in block.splitlines()
        if line.strip().startswith("facebooth ")
    ]
    assert len(lines) >= 8  # the workflow's commands were found
    problems = [why for line in lines if (why := check_command(parser, line[len("facebooth ") :]))]
    assert problems == []
