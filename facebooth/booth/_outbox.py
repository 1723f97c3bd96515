"""The outbox: identify, verify and failed-capture events kept when the gallery could not
store them.

When the gallery's write of an identify or verify event finally fails (busy, read-only,
unreachable), the result is not lost: :class:`~facebooth.booth.Booth` writes it to an
outbox folder, one JSON file per result, and raises :class:`ResultNotStored` (which
carries the result, so that the caller can still show it). A refused frame set's
failed-capture event goes there the same way, and the refusal is still raised
(:class:`~facebooth.booth.CaptureRejected`, whose ``kept`` names the file). Files hold
what the event would have held in plaintext (candidates, a failed capture's source path
and reason): they are the owner's only. :func:`replay_outbox` stores the kept events once
the gallery is back.

Each file is named ``CAPTURE_HASH-ATTEMPT_ID.json`` (the frame set's content hash and a
random id of the attempt), written atomically (a temporary file renamed into place) and
readable by its owner only (0600, in a 0700 folder when the outbox is created). It
holds::

    {"format": "facebooth-outbox", "version": 1, "attempt_id": ..., "kind": "identify",
     "kept_at": ..., "gallery": ..., "reason": ..., "event": {...}, "result": {...}}

``event`` is what would have been stored (the arguments of the gallery's
``record_identification`` / ``record_verification`` / ``record_failed_capture``, with the
attempt's time);
``result`` is what the command printed.

A replay claims each file by renaming it to ``*.storing`` before the write and removes it
after the commit, so a file is stored once. A ``*.storing`` file left by a replay that
stopped between the two (a crash, a connection lost during the commit) is looked up in
the gallery (same kind, capture hash and time) before it is stored again. One replay runs
at a time on an outbox (a lock file, ``.replay.lock``).
"""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import os
import re
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from facebooth._command import jsonable
from facebooth.outputs._files import write_private_text

DEFAULT_OUTBOX = "facebooth-outbox"
"""The outbox folder of the command line, relative to the working folder."""

FORMAT = "facebooth-outbox"
VERSION = 1
MAX_ENTRY_BYTES = 1024 * 1024
"""Largest outbox file read (a result with its candidates is a few kilobytes)."""

KEPT_SUFFIX = ".json"
CLAIMED_SUFFIX = ".storing"
LOCK_FILE = ".replay.lock"
_NAME = re.compile(r"[0-9a-f]{1,128}-[0-9a-f]{32}")


class ResultNotStored(RuntimeError):
    """A result was computed but the gallery could not store its event.

    The message is one line: the gallery's error and where the result is kept.

    Attributes
    ----------
    payload : dict
        The result as the command shows it (``event_id`` None).
    kept : pathlib.Path or None
        The outbox file that keeps it; None when no outbox was given or writing it
        failed (``keep_error`` says why).
    keep_error : str or None
        Why the result could not be kept in the outbox.
    """

    def __init__(self, error: Exception, payload: dict, kept: Path | None, keep_error=None):
        if kept is not None:
            where = f"the result is kept in {kept} (store it later with 'facebooth outbox replay')"
        elif keep_error is not None:
            where = f"the result could not be kept in the outbox either: {keep_error}"
        else:
            where = "the result is not kept (no outbox)"
        super().__init__(f"{error}; {where}")
        self.payload = payload
        self.kept = kept
        self.keep_error = keep_error


@dataclass(frozen=True)
class KeptResult:
    """One result in the outbox.

    Attributes
    ----------
    path : pathlib.Path
        Its file.
    attempt_id : str
        The random id of the attempt (32 hex digits).
    kind : {"identify", "verify", "failed_capture"}
    capture_hash : str
        Content hash of the probe frame set.
    occurred_at : datetime.datetime
        When the attempt was made (timezone-aware); the stored event keeps this time.
    event : dict
        What is to be stored (see :func:`facebooth.booth._services.store_event`).
    result : dict
        What the command printed.
    claimed : bool
        A replay claimed it and stopped before removing it: it may be stored already.
    """

    path: Path
    attempt_id: str
    kind: str
    capture_hash: str
    occurred_at: dt.datetime
    event: dict
    result: dict
    claimed: bool = False

    def to_dict(self) -> dict:
        return {
            "file": str(self.path),
            "attempt_id": self.attempt_id,
            "kind": self.kind,
            "capture_hash": self.capture_hash,
            "occurred_at": self.occurred_at.isoformat(),
            "decision": self.event.get("decision"),
            "claimed": self.claimed,
        }


@dataclass
class OutboxReplay:
    """What a replay did: each list holds one dict per file.

    ``stored`` (file, kind, event_id), ``already_stored`` (file, kind, event_id: a claimed
    file whose event the gallery holds), ``refused`` (file, reason: left in the outbox),
    ``left`` (files not tried because the gallery failed), ``error`` (that failure).
    """

    stored: list = field(default_factory=list)
    already_stored: list = field(default_factory=list)
    refused: list = field(default_factory=list)
    left: list = field(default_factory=list)
    error: str | None = None

    def to_dict(self) -> dict:
        return {
            "stored": self.stored,
            "already_stored": self.already_stored,
            "refused": self.refused,
            "left": self.left,
            "error": self.error,
        }


def keep_result(folder, event: dict, result: dict, *, gallery: str = "", reason: str = "") -> Path:
    """Write one result to the outbox ``folder`` (created 0700 when missing); its file's
    absolute path.

    Parameters
    ----------
    folder : path-like
    event : dict
        The event to store later (:func:`facebooth.booth._services.identify_event`).
    result : dict
        The result as shown.
    gallery : str
        The gallery it was meant for (URL without password), for the reader.
    reason : str
        Why it was not stored.

    Raises
    ------
    OSError
        The folder or the file could not be written (nothing is left behind).
    """
    folder = Path(folder).expanduser()
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    folder = folder.resolve()  # the file is named absolutely in messages
    capture_hash = str(event.get("capture_hash") or "0")
    if not re.fullmatch(r"[0-9a-f]{1,128}", capture_hash):
        raise ValueError(f"event 'capture_hash' must be hex digits; got {capture_hash!r}")
    attempt_id = uuid.uuid4().hex
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "attempt_id": attempt_id,
        "kind": event.get("kind"),
        "kept_at": dt.datetime.now(dt.UTC).isoformat(),
        "gallery": gallery,
        "reason": reason,
        "event": event,
        "result": jsonable(result),
    }
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    final = folder / f"{capture_hash}-{attempt_id}{KEPT_SUFFIX}"
    write_private_text(final, text)
    _sync_folder(folder)
    return final


def read_outbox(folder) -> tuple[list[KeptResult], list[dict]]:
    """The results kept in ``folder``, oldest first, and the files that cannot be read.

    A missing folder holds nothing. Each unreadable file is reported as a dict with
    ``file`` and ``reason`` (it stays where it is).
    """
    folder = Path(folder)
    if not folder.exists():
        return [], []
    if not folder.is_dir():
        raise NotADirectoryError(f"outbox {folder} is not a folder")
    kept, unreadable = [], []
    for path in sorted(folder.iterdir()):
        suffix = path.suffix
        if suffix not in (KEPT_SUFFIX, CLAIMED_SUFFIX) or path.name.startswith("."):
            continue
        try:
            kept.append(_read_entry(path, claimed=suffix == CLAIMED_SUFFIX))
        except (OSError, ValueError) as exc:
            unreadable.append({"file": str(path), "reason": str(exc)})
    kept.sort(key=lambda k: (k.occurred_at, k.path.name))
    return kept, unreadable


def replay_outbox(gallery, folder) -> OutboxReplay:
    """Store the results kept in ``folder`` in ``gallery``; each file is stored once.

    Files are tried oldest first. A stored one is removed. One the gallery refuses (a
    candidate erased meanwhile, a malformed file) stays, with its reason. When the gallery
    fails (busy, unreachable) the replay stops and the rest stay for the next one.

    Raises
    ------
    RuntimeError
        Another replay of this outbox is running.
    """
    from facebooth.booth._services import store_event
    from gallery_db import GalleryBusyError, GalleryError, GalleryUnavailableError

    report = OutboxReplay()
    folder = Path(folder)
    if not folder.is_dir():
        return report
    with _replay_lock(folder):
        kept, unreadable = read_outbox(folder)
        report.refused.extend(unreadable)
        for i, entry in enumerate(kept):
            claimed = entry.path.with_suffix(CLAIMED_SUFFIX)
            if not entry.claimed:
                os.replace(entry.path, claimed)
                _sync_folder(folder)
            try:
                found = _stored_event(gallery, entry) if entry.claimed else None
                if found is not None:
                    claimed.unlink()
                    report.already_stored.append(_row(entry, found))
                    continue
                event_id = store_event(gallery, entry.event)
            except GalleryUnavailableError as exc:
                if isinstance(exc, GalleryBusyError):  # nothing of it was stored
                    os.replace(claimed, entry.path.with_suffix(KEPT_SUFFIX))
                # else: the commit may have happened; left claimed, looked up next time
                report.error = str(exc)
                report.left.extend(str(e.path) for e in kept[i:])
                break
            except (GalleryError, ValueError, TypeError) as exc:
                os.replace(claimed, entry.path.with_suffix(KEPT_SUFFIX))
                report.refused.append({"file": str(entry.path), "reason": str(exc)})
                continue
            claimed.unlink()
            report.stored.append(_row(entry, event_id))
        _sync_folder(folder)
    return report


def _row(entry: KeptResult, event_id: int) -> dict:
    return {
        "file": str(entry.path.with_suffix(KEPT_SUFFIX)),
        "kind": entry.kind,
        "event_id": event_id,
    }


def _read_entry(path: Path, *, claimed: bool) -> KeptResult:
    from facebooth.booth._services import EVENT_FIELDS

    stem = path.name[: -len(path.suffix)]
    if not _NAME.fullmatch(stem):
        raise ValueError(f"{path.name} is not named CAPTURE_HASH-ATTEMPT_ID{path.suffix}")
    if path.is_symlink() or not path.is_file():
        raise ValueError("not a regular file")
    if path.stat().st_size > MAX_ENTRY_BYTES:
        raise ValueError(f"larger than {MAX_ENTRY_BYTES} bytes")
    try:
        doc = json.loads(path.read_bytes())
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ValueError(f"not a JSON outbox file ({type(exc).__name__})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ValueError(f"not a {FORMAT} file")
    if doc.get("version") != VERSION:
        raise ValueError(f"outbox format version {doc.get('version')!r}; this reads {VERSION}")
    event = doc.get("event")
    kind = event.get("kind") if isinstance(event, dict) else None
    if kind not in EVENT_FIELDS or set(event) != set(EVENT_FIELDS[kind]):
        raise ValueError("its 'event' is not an identify, verify or failed-capture event")
    capture_hash, attempt_id = stem.split("-")
    if event.get("capture_hash") != capture_hash or doc.get("attempt_id") != attempt_id:
        raise ValueError("its name does not match its capture hash and attempt id")
    try:
        when = dt.datetime.fromisoformat(event["occurred_at"])
    except (TypeError, ValueError):
        raise ValueError(
            f"'occurred_at' is not an ISO 8601 time: {event['occurred_at']!r}"
        ) from None
    if when.tzinfo is None:
        raise ValueError(f"'occurred_at' has no time zone: {event['occurred_at']!r}")
    result = doc.get("result")
    return KeptResult(
        path=path,
        attempt_id=attempt_id,
        kind=kind,
        capture_hash=capture_hash,
        occurred_at=when,
        event=event,
        result=result if isinstance(result, dict) else {},
        claimed=claimed,
    )


def _stored_event(gallery, entry: KeptResult) -> int | None:
    """The id of ``entry``'s event if the gallery holds it (same kind, hash and time).

    One look-up by capture hash (indexed): only for a file a replay claimed and did not
    finish.
    """
    events = gallery.events(
        kind=entry.kind, capture_hash=entry.capture_hash, since=entry.occurred_at, limit=None
    )
    for e in events:
        if e.occurred_at == entry.occurred_at:
            return e.id
    return None


@contextlib.contextmanager
def _replay_lock(folder: Path):
    import fcntl

    fd = os.open(folder / LOCK_FILE, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RuntimeError(f"outbox {folder} is being replayed by another process") from None
        yield
    finally:
        os.close(fd)


def _sync_folder(folder: Path) -> None:
    """Make the folder's renames durable (where the system allows opening folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
