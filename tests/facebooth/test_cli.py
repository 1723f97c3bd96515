"""The command line: help, version, errors and exit codes, and the README's commands."""

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from facebooth import __version__
from facebooth.cli._main import build_parser, main

ROOT = Path(__file__).resolve().parents[2]


def test_version_and_help(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"facebooth {__version__}"
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "demo" in capsys.readouterr().out


def test_every_subcommand_has_help(capsys):
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {"demo", "synth", "bench", "eval"} <= set(sub.choices)
    for name in sub.choices:
        with pytest.raises(SystemExit) as exc:
            main([name, "--help"])
        assert exc.value.code == 0, name
        assert "usage: facebooth" in capsys.readouterr().out


def test_usage_error_is_one_line_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--subjects", "two"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("facebooth synth: error:") and "--subjects" in err[-1]
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--subjects", "0", "--out", "x"])
    assert exc.value.code == 2
    assert (
        capsys.readouterr().err.strip()
        == "facebooth synth: error: argument --subjects: must be at least 1; got 0"
    )


def test_failure_is_one_line_exit_1_traceback_with_debug(tmp_path, capsys):
    out = tmp_path / "full"
    out.mkdir()
    (out / "something").write_text("x")
    assert main(["synth", "--subjects", "1", "--sessions", "1", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is not empty" in err
    assert main(["--debug", "synth", "--subjects", "1", "--sessions", "1", "--out", str(out)]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_json_errors_are_one_json_object_on_stdout(tmp_path, capsys):
    out = tmp_path / "full"
    out.mkdir()
    (out / "something").write_text("x")
    args = ["synth", "--subjects", "1", "--sessions", "1", "--out", str(out)]
    assert main([*args, "--json"]) == 1
    captured = capsys.readouterr()
    error = json.loads(captured.out)
    assert error["exit_code"] == 1 and "is not empty" in error["error"]
    assert captured.err == f"facebooth synth: error: {error['error']}\n"
    # without --json nothing goes to stdout
    assert main(args) == 1
    assert capsys.readouterr().out == ""
    # a usage error that argparse finds, with --json
    with pytest.raises(SystemExit) as exc:
        main(["synth", "--subjects", "0", "--out", str(out), "--json"])
    assert exc.value.code == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {
        "error": captured.err.strip(),
        "exit_code": 2,
    }


def test_synth_json_summary_and_determinism(tmp_path, capsys):
    args = ["synth", "--subjects", "2", "--sessions", "1", "--seed", "4", "--json", "--no-motion"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["subjects"] == 2 and summary["sessions"] == 1 and summary["framesets"] == 2
    manifest = Path(summary["manifest"]).read_text().splitlines()
    assert manifest[0] == "subject,session,path,truth" and len(manifest) == 3
    assert Path(summary["calibration"], "frameset.json").is_file()
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    capsys.readouterr()
    for f in sorted((tmp_path / "a").rglob("*.png")):
        twin = tmp_path / "b" / f.relative_to(tmp_path / "a")
        assert f.read_bytes() == twin.read_bytes(), f


def _quick_start_commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.*?)\n```", section, flags=re.S)


def test_readme_quick_start_has_two_commands_and_ci_runs_the_test_one():
    commands = _quick_start_commands()
    assert len(commands) == 2 and all("\n" not in c for c in commands)
    demo, tests = commands
    assert demo.endswith("facebooth demo") and "pip install ." in demo
    assert "[test]" in tests and "pytest" in tests
    ci = (ROOT / ".ci" / "run").read_text()
    assert tests in ci.splitlines()
    assert "facebooth demo" in ci


def test_python_dash_m_entry_point():
    out = subprocess.run(
        [sys.executable, "-m", "facebooth", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == f"facebooth {__version__}"


def test_what_a_command_writes_only_its_owner_can_read(tmp_path):
    # Synthetic walkers with ground truth stand in for any output holding a face.
    previous = os.umask(0o022)  # a usual umask: files 0644, folders 0755
    try:
        out = tmp_path / "synth"
        assert main(["synth", "--subjects", "1", "--sessions", "1", "--out", str(out)]) == 0
        assert os.umask(0o022) == 0o022  # the command gave the caller's umask back
    finally:
        os.umask(previous)
    written = [out, *out.rglob("*")]
    assert any(p.is_file() for p in written)
    for p in written:
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode & 0o077 == 0, f"{p.relative_to(tmp_path)} is {oct(mode)}"
