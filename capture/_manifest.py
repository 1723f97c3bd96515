"""Labelled-gallery manifests: which frame set shows which subject in which session.

The common format of every labelled data set of the project. CSV with a header
``subject,session,path[,truth]`` or JSON ``{"entries": [{"subject": ..., "session": ...,
"path": ..., "truth": ...}]}``; relative paths are relative to the manifest's folder.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass
from pathlib import Path

from capture._untrusted import check_text, parse_json, read_bounded


@dataclass(frozen=True)
class ManifestEntry:
    """One labelled capture: subject and session labels and the frame set folder."""

    subject: str
    session: str
    path: Path
    truth: Path | None = None


MAX_MANIFEST_BYTES = 16 * 1024 * 1024
"""Largest manifest read: 16 MiB."""

MAX_MANIFEST_ROWS = 100_000
"""Most rows of one manifest (each path is resolved: some 25 µs a row)."""


def read_manifest(path, *, allow_outside=None) -> list[ManifestEntry]:
    """Read a CSV or JSON manifest; paths come back absolute.

    Every row's path (and truth) must lie inside the manifest's folder once resolved
    (symbolic links followed), or inside ``allow_outside`` when it is given.

    Parameters
    ----------
    path : path-like
        The manifest: ``.json`` for JSON, anything else for CSV (UTF-8).
    allow_outside : path-like, optional
        An existing folder outside the manifest's where rows may point too (e.g. a
        shared data set). Default: none.

    Raises
    ------
    FileNotFoundError
        The manifest is missing.
    ValueError
        The manifest is malformed, larger than :data:`MAX_MANIFEST_BYTES` or
        :data:`MAX_MANIFEST_ROWS`, or a row lacks
        a field or points outside the allowed folders.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"manifest not found: {path}")
    base = path.parent
    roots = [base.resolve()]
    if allow_outside is not None:
        extra = Path(allow_outside)
        if not extra.is_dir():
            raise ValueError(f"allow_outside must be an existing folder; got {allow_outside!r}")
        roots.append(extra.resolve())
    where = f"manifest {path}"
    raw = read_bounded(path, MAX_MANIFEST_BYTES, "manifest")
    if path.suffix.lower() == ".json":
        doc = parse_json(raw, where)
        rows = doc.get("entries") if isinstance(doc, dict) else None
        if not isinstance(rows, list):
            raise ValueError(f"manifest {path}: expected an object with an 'entries' list")
        if len(rows) > MAX_MANIFEST_ROWS:
            raise ValueError(f"{where}: {len(rows)} entries; at most {MAX_MANIFEST_ROWS}")
    else:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise ValueError(
                f"{where}: not UTF-8 text (invalid byte at offset {exc.start})"
            ) from None
        try:
            reader = csv.DictReader(io.StringIO(text))
            needed = {"subject", "session", "path"}
            if reader.fieldnames is None or not needed <= set(reader.fieldnames):
                raise ValueError(
                    f"manifest {path}: header must name subject, session and path; "
                    f"got {reader.fieldnames}"
                )
            rows = []
            for row in reader:
                if len(rows) == MAX_MANIFEST_ROWS:
                    raise ValueError(f"{where}: more than {MAX_MANIFEST_ROWS} rows")
                rows.append(row)
        except csv.Error as exc:
            raise ValueError(f"{where}: not valid CSV ({exc})") from None
    entries = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not all(
            row.get(k) not in (None, "") for k in ("subject", "session", "path")
        ):
            raise ValueError(f"manifest {path}: entry {i} lacks subject, session or path")
        truth = row.get("truth") or None
        entries.append(
            ManifestEntry(
                subject=_label(row["subject"], f"{where}: entry {i} subject"),
                session=_label(row["session"], f"{where}: entry {i} session"),
                path=_allowed(base, row["path"], roots, f"{where}: entry {i} path"),
                truth=_allowed(base, truth, roots, f"{where}: entry {i} truth") if truth else None,
            )
        )
    return entries


def _label(value, where: str) -> str:
    if isinstance(value, int) and not isinstance(value, bool):
        value = str(value)
    return check_text(value, where)


def _allowed(base: Path, value, roots, where: str) -> Path:
    """``value`` (relative to ``base`` or absolute) resolved; refused outside ``roots``."""
    if not isinstance(value, str):
        raise ValueError(f"{where} must be a string; got {type(value).__name__}")
    if "\x00" in value:
        raise ValueError(f"{where} holds a NUL character: {value!r:.80}")
    try:
        resolved = (base / value).resolve()
    except (OSError, RuntimeError, ValueError) as exc:  # a link loop, an unencodable name
        raise ValueError(f"{where} {value!r:.80} cannot be resolved ({exc})") from None
    if not any(resolved.is_relative_to(root) for root in roots):
        allowed = " or ".join(str(r) for r in roots)
        raise ValueError(
            f"{where} {value!r:.80} resolves to {resolved}, outside {allowed} "
            "(only `facebooth enroll --allow-outside DIR` reads rows from another folder)"
        )
    return resolved


def write_manifest(entries, path) -> Path:
    """Write entries as CSV (or JSON for a ``.json`` path), paths relative to its folder."""
    path = Path(path)
    base = path.parent.resolve()

    def rel(p):
        if p is None:
            return ""
        p = Path(p).resolve()
        try:
            return p.relative_to(base).as_posix()
        except ValueError:
            return str(p)

    rows = [
        {"subject": e.subject, "session": e.session, "path": rel(e.path), "truth": rel(e.truth)}
        for e in entries
    ]
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".json":
        path.write_text(json.dumps({"entries": rows}, indent=2))
    else:
        buf = io.StringIO()
        writer = csv.DictWriter(
            buf, fieldnames=["subject", "session", "path", "truth"], lineterminator="\n"
        )
        writer.writeheader()
        writer.writerows(rows)
        path.write_text(buf.getvalue())
    return path
