"""``facebooth keys`` and ``facebooth serve``: keys shown once and stored hashed, listed,
revoked; the server on loopback, its --help without the web stack."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from facebooth.cli._main import main
from gallery_db import Gallery
from tests.facebooth._usage import usage_error

ROOT = Path(__file__).resolve().parents[2]


def _json(capsys, argv):
    code = main([*argv, "--json"])
    out = capsys.readouterr().out
    return code, json.loads(out)


def test_keys_create_list_revoke(tmp_path, capsys):
    db = str(tmp_path / "g.sqlite")
    Gallery(db, create=True).close()
    code, made = _json(
        capsys, ["keys", "create", "--role", "booth", "--name", "booth-7", "--db", db]
    )
    assert code == 0 and made["role"] == "booth" and made["name"] == "booth-7"
    with Gallery(db) as g:
        assert g.authenticate_api_key(made["key"]).key_id == made["key_id"]
        with g.engine.connect() as connection:
            stored = connection.exec_driver_sql("SELECT secret_hash FROM api_key").scalar()
    assert stored.startswith("$argon2id$") and made["key"].split("_")[2] not in stored
    code, listed = _json(capsys, ["keys", "list", "--db", db])
    assert [k["key_id"] for k in listed["keys"]] == [made["key_id"]]
    assert "key" not in listed["keys"][0]  # never shown again
    code, revoked = _json(capsys, ["keys", "revoke", made["key_id"], "--db", db])
    assert code == 0 and revoked["revoked"] is True
    code, active = _json(capsys, ["keys", "list", "--active", "--db", db])
    assert active["keys"] == []
    assert main(["keys", "revoke", "0123456789ab", "--db", db]) == 1
    assert "no API key 0123456789ab" in capsys.readouterr().err


def test_keys_create_refuses_an_unknown_role(capsys):
    assert "--role" in usage_error(capsys, ["keys", "create", "--role", "root", "--name", "x"])


def test_serve_help_does_not_import_the_web_stack():
    code = (
        "import sys; from facebooth.cli._main import build_parser; build_parser(); "
        "print(sorted(m for m in ('fastapi', 'uvicorn', 'starlette', 'argon2') if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_serve_answers_on_loopback(tmp_path):
    db = str(tmp_path / "g.sqlite")
    Gallery(db, create=True).close()
    port = _free_port()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "facebooth",
            "serve",
            "--db",
            db,
            "--port",
            str(port),
            "--workers",
            "1",
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=2)
                break
            except httpx.TransportError:
                assert server.poll() is None, server.stdout.read().decode()
                assert time.monotonic() < deadline, "the server did not answer within 60 s"
                time.sleep(0.25)
        assert r.status_code == 200
        health = r.json()
        assert health["executor"] == "process" and health["workers"] == 1
        assert health["booth"].startswith("no active calibration")
        r = httpx.get(f"http://127.0.0.1:{port}/v1/subjects", timeout=5)
        assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
    finally:
        server.terminate()
        server.wait(timeout=30)
