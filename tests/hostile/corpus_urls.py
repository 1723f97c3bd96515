"""Hostile database URLs: what ``facebooth --db URL`` and ``open_gallery(url)`` are given.

Every case names a URL (built under the case's folder where it names a file) and opens
it with :func:`facebooth.booth.open_gallery`, as the commands do (``create=True`` where a
command would create the gallery). A refusal is one line naming the database with any
password hidden (every PostgreSQL URL here holds :data:`SECRET`, and the match refuses a
message that shows it), and no file appears in the case's folder or the working folder.
PostgreSQL is reached only on 127.0.0.1: a closed port, and a port that accepts the
connection and never answers (bounded by the connect timeout).
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

from tests.hostile.corpus import ACCEPTED, REFUSED, Case, png

GROUP = "urls"
SECRET = "S3cretPw"


def hidden(match: str) -> str:
    """``match``, and the message must not hold the password."""
    return rf"^(?!.*{SECRET})(?=.*(?:{match}))"


def _listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


def url_case(name, url, match="", *, create=False, expect=REFUSED, setup=None, check=None):
    """``url(tmp)`` (or a string) opened with ``create``; ``setup(tmp)`` writes files first."""

    def build(tmp):
        state = setup(tmp) if setup is not None else None
        text = url(tmp) if callable(url) else url
        run = _open(tmp, text, create, expect, state)
        run.url = text  # for the command-line run of the same case (url_of)
        return run

    return Case(name, GROUP, build, expect, match, check, errors=_gallery_errors())


def url_of(case: Case, tmp: Path) -> str:
    """Build ``case`` under ``tmp`` and return its URL (to give it to ``--db``)."""
    return case.build(tmp).url


def _gallery_errors():
    from gallery_db import GalleryError

    return (GalleryError,)


def _open(tmp: Path, url: str, create: bool, expect: str, state):
    from facebooth.booth import open_gallery

    def run():
        before, cwd = _listing(tmp), os.getcwd()
        os.chdir(tmp)  # an empty URL must not become ./facebooth.sqlite here
        try:
            gallery = open_gallery(url, create=create)
            revision = gallery.schema_revision
            gallery.close()
            return revision
        finally:
            os.chdir(cwd)
            if isinstance(state, socket.socket):
                state.close()
            if expect == REFUSED and _listing(tmp) != before:
                new = sorted(set(_listing(tmp)) - set(before))
                raise AssertionError(f"a refused URL created {new}")

    return run


def _head(revision) -> bool:
    from gallery_db import head_revision

    return revision == head_revision()


def _silent_server(tmp):
    """A TCP port on 127.0.0.1 that accepts connections and never answers."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    (tmp / "port").write_text(str(server.getsockname()[1]))
    return server


def _file(name, data: bytes):
    def setup(tmp):
        (tmp / name).write_bytes(data)

    return setup


def _pg(query="", port="1"):
    return f"postgresql+psycopg://booth:{SECRET}@127.0.0.1:{port}/gallery{query}"


def url_cases() -> list[Case]:
    return [
        url_case("empty URL", "", "db must be"),
        url_case("empty URL, creating", "", "db must be", create=True),
        url_case("whitespace URL", "  \t", "db must be", create=True),
        url_case(
            "mysql:// URL", f"mysql://booth:{SECRET}@db/gallery", hidden("SQLite or PostgreSQL")
        ),
        url_case("http:// URL", "http://example.com/gallery", "SQLite or PostgreSQL"),
        url_case("file:/// URL", lambda tmp: f"file://{tmp}/g.sqlite", "SQLite or PostgreSQL"),
        url_case(
            "sqlite:// into a missing folder",
            lambda tmp: f"sqlite:///{tmp}/missing/g.sqlite",
            "no folder",
            create=True,
        ),
        url_case(
            "sqlite:// of a missing file, not creating",
            lambda tmp: f"sqlite:///{tmp}/g.sqlite",
            "no gallery database",
        ),
        url_case(
            "sqlite:// of a folder", lambda tmp: f"sqlite:///{tmp}", "unable to open", create=True
        ),
        url_case(
            "SQLite file of random bytes",
            lambda tmp: str(tmp / "g.sqlite"),
            "not a database",
            setup=_file("g.sqlite", os.urandom(4096)),
            create=True,
        ),
        url_case(
            "SQLite file that is a PNG",
            lambda tmp: str(tmp / "g.sqlite"),
            "not a database",
            setup=_file("g.sqlite", png([[0, 1], [2, 3]])),
            create=True,
        ),
        url_case(
            "empty file, not creating",
            lambda tmp: str(tmp / "g.sqlite"),
            "no facebooth schema",
            setup=_file("g.sqlite", b""),
        ),
        url_case(
            "empty file, creating (a valid new gallery)",
            lambda tmp: str(tmp / "g.sqlite"),
            expect=ACCEPTED,
            check=_head,
            setup=_file("g.sqlite", b""),
            create=True,
        ),
        url_case("path with a NUL", lambda tmp: f"{tmp}/g\x00.sqlite", "NUL", create=True),
        url_case(
            "sqlite:// with a NUL", lambda tmp: f"sqlite:///{tmp}/g\x00.sqlite", "NUL", create=True
        ),
        url_case("sqlite:// URL of 100 kB", "sqlite:///" + "a/" * 50_000, "at most", create=True),
        url_case(
            "postgresql URL of 100 kB with a password",
            f"postgresql://booth:{SECRET}@" + "h" * 100_000 + "/gallery",
            hidden("at most"),
        ),
        url_case("postgresql closed port on 127.0.0.1", _pg(), hidden("refused|failed")),
        url_case(
            "postgresql port that never answers (connect timeout)",
            lambda tmp: _pg(port=(tmp / "port").read_text()),
            hidden("timeout"),
            setup=_silent_server,
        ),
        url_case("postgresql sslmode=bogus", _pg("?sslmode=bogus"), hidden("sslmode")),
        url_case("postgresql unknown option", _pg("?bogus=1"), hidden("bogus")),
        url_case(
            "postgresql connect_timeout=abc", _pg("?connect_timeout=abc"), hidden("connect_timeout")
        ),
        url_case(
            "postgresql password in the query",
            f"postgresql+psycopg://booth@127.0.0.1:1/gallery?password={SECRET}",
            hidden("refused|failed"),
        ),
        url_case(
            "postgresql unescaped @ in the password",
            f"postgresql+psycopg://booth:{SECRET}@x@127.0.0.1:1/gallery",
            hidden("%40"),
        ),
        url_case(
            "postgresql port not a number", f"postgresql://booth:{SECRET}@h:port/g", hidden("URL")
        ),
    ]
