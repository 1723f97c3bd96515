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


@dataclass(frozen=True)
class ManifestEntry:
    """One labelled capture: subject and session labels and the frame set folder."""

    subject: str
    session: str
    path: Path
    truth: Path | None = None


def read_manifest(path) -> list[ManifestEntry]:
    """Read a CSV or JSON manifest; paths come back absolute."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"manifest not found: {path}")
    base = path.parent
    text = path.read_text()
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(
                f"manifest {path}: not valid JSON ({exc.msg} at line {exc.lineno})"
            ) from None
        rows = doc.get("entries") if isinstance(doc, dict) else None
        if not isinstance(rows, list):
            raise ValueError(f"manifest {path}: expected an object with an 'entries' list")
    else:
        reader = csv.DictReader(io.StringIO(text))
        needed = {"subject", "session", "path"}
        if reader.fieldnames is None or not needed <= set(reader.fieldnames):
            raise ValueError(
                f"manifest {path}: header must name subject, session and path; got {reader.fieldnames}"
            )
        rows = list(reader)
    entries = []
    for i, row in enumerate(rows):
        if not isinstance(row, dict) or not all(
            row.get(k) not in (None, "") for k in ("subject", "session", "path")
        ):
            raise ValueError(f"manifest {path}: entry {i} lacks subject, session or path")
        truth = row.get("truth") or None
        entries.append(
            ManifestEntry(
                subject=str(row["subject"]),
                session=str(row["session"]),
                path=(base / row["path"]).resolve(),
                truth=(base / truth).resolve() if truth else None,
            )
        )
    return entries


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
