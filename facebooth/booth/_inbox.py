"""An inbox the booth drops frame sets into, watched so that no item can stop the watch.

A frame set is a folder ``INBOX/<name>/`` whose ``frameset.json`` names only files that
exist. The booth should write ``<name>.part`` and rename it when complete; names starting
with ``.`` are ignored. Each item goes through three folders:

``processing/<name>/``
    Claimed. ``attempt.json`` (written before the claim) names the attempt: an id and
    the time it started.
``done/<name>/``
    Identified; ``result.json`` holds the result.
``failed/<name>/``
    Refused, unreadable, hostile or incomplete; ``reason.txt`` says why in one line.

Guarantees:

- **Isolation.** Any exception from one item (``ValueError``, ``OSError``,
  ``RecursionError``, ``MemoryError``, a bug; anything but ``KeyboardInterrupt`` and
  ``SystemExit``) sends that item to ``failed/`` with its reason, and the watch goes on.
- **Pauses, not exits.** A locked or unreachable gallery (SQLAlchemy's
  ``OperationalError`` and ``InterfaceError``, the gallery's busy and unavailable errors)
  or an inbox that cannot be written pauses the watch with exponential backoff (bounded
  by ``max_pause``) and retries the same item, which stays where a restart finds it.
- **Resume by content and attempt.** An item found in ``processing/`` (after a stop or a
  crash) is finished from its ``result.json``, else from the identify (or failed-capture)
  event stored for its content hash *since its attempt started*, and identified again only
  when there is none. So a crash after the event was stored stores no second event, and a
  frame set dropped again later (a new attempt) is identified afresh; the earlier result
  is kept as history (``done/<name>.1/``, ``done/<name>.2/``, ...; the newest result is
  always ``done/<name>/``).
- **Incomplete items time out.** An item that stays not ready (``frameset.json`` missing
  or not yet valid JSON, a frame it names missing, or still ``.part``) longer than
  ``incomplete_timeout`` seconds after its newest change goes to ``failed/`` with reason
  ``incomplete: ...``.
- **Bounded input.** Frame sets are loaded with the booth's rig, so images of another size
  are refused from their headers before decoding (see :func:`capture.load_frameset`).

One watcher per inbox: a second one started on the same folder would take the first
one's items in ``processing/`` for left-overs.

An inbox entry that is a symbolic link is refused unread (``failed/<name>`` keeps the
link, ``failed/<name>.reason.txt`` the reason); plain files in the inbox are left alone.

Attempt, result and reason files are written atomically (a temporary file, then a
rename), 0600.
The watcher's own file names in an item (``attempt.json``, ``result.json``,
``reason.txt``) are replaced when the item is claimed: an item copied back from
``done/`` is a new attempt.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

from facebooth.outputs._files import write_private_text

STATE_DIRS = ("processing", "done", "failed")
ATTEMPT_FILE = "attempt.json"
RESULT_FILE = "result.json"
REASON_FILE = "reason.txt"
WATCHER_FILES = (ATTEMPT_FILE, RESULT_FILE, REASON_FILE)

MAX_ITEM_ENTRIES = 10_000
"""Entries looked at (recursively) for an item's newest change."""

MAX_REASON_CHARS = 500
"""A reason is one line of at most this many characters."""

READY_MAX_MANIFEST_BYTES = 1024 * 1024
READY_MAX_FILES = 256
"""A larger ``frameset.json``, or one naming more files, is not read to decide whether the
item is complete: it is handed to the loader, which refuses it with a reason."""


class InboxWatcher:
    """Identify the frame sets dropped into an inbox folder, one item at a time.

    Parameters
    ----------
    booth : facebooth.booth.Booth
        The booth that identifies (its rig checks the frames' size before decoding).
    root : path-like
        The inbox folder; ``processing/``, ``done/`` and ``failed/`` are created in it.
    top_k : int
        Candidates per walker.
    incomplete_timeout : float
        Seconds an item may stay not ready after its newest change before it goes to
        ``failed/``.
    first_pause, max_pause : float
        Seconds of the first pause when the gallery or the inbox is unavailable; each
        further pause doubles, up to ``max_pause``.
    clock : callable, optional
        Seconds since the epoch, compared with file times (default :func:`time.time`).
    sleep : callable, optional
        Waits a number of seconds (default :func:`time.sleep`); pauses are waited in
        steps of at most 0.25 s so that ``stop`` is heard.
    stop : callable, optional
        Returns True when the watch should end: the item in hand is finished (a paused one
        is left in ``processing/``) and :meth:`run` returns.
    on_notice : callable, optional
        Called as ``on_notice(name, message)`` with a one-line message before each pause
        and when an inbox entry is skipped for this look (e.g. it cannot be moved).

    Notes
    -----
    The look-up of a stored event reads the gallery's events newest first, back to the
    start of the item's attempt (so its cost grows with the events stored since then, not
    with the gallery). No exception leaves :meth:`process` except ``KeyboardInterrupt``
    and ``SystemExit``.
    """

    def __init__(
        self,
        booth,
        root,
        *,
        top_k: int = 5,
        incomplete_timeout: float = 300.0,
        first_pause: float = 0.5,
        max_pause: float = 60.0,
        clock: Callable[[], float] | None = None,
        sleep: Callable[[float], object] | None = None,
        stop: Callable[[], bool] | None = None,
        on_notice: Callable[[str, str], object] | None = None,
    ):
        for name, value in (
            ("incomplete_timeout", incomplete_timeout),
            ("first_pause", first_pause),
            ("max_pause", max_pause),
        ):
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise ValueError(f"{name} must be a positive number of seconds; got {value!r}")
        if max_pause < first_pause:
            raise ValueError(
                f"max_pause must be at least first_pause ({first_pause}); got {max_pause!r}"
            )
        if isinstance(top_k, bool) or not isinstance(top_k, int) or top_k < 1:
            raise ValueError(f"top_k must be a positive integer; got {top_k!r}")
        self.booth = booth
        self.root = Path(root)
        self.top_k = top_k
        self.incomplete_timeout = float(incomplete_timeout)
        self.first_pause = float(first_pause)
        self.max_pause = float(max_pause)
        self._clock = clock or time.time
        self._sleep = sleep or time.sleep
        self._stop = stop or (lambda: False)
        self._notice = on_notice or (lambda name, message: None)
        if not self.root.is_dir():
            raise ValueError(f"inbox {self.root} is not a folder")
        for name in STATE_DIRS:
            (self.root / name).mkdir(exist_ok=True)

    # -- the loop ------------------------------------------------------------------------
    def run(self, *, once: bool = False, poll: float = 1.0) -> Iterator[dict]:
        """Finish what ``processing/`` holds, then look at the inbox every ``poll`` seconds.

        Yields the outcome of each item (see :meth:`process`). With ``once``, one look at
        the inbox and return.
        """
        yield from self.recover()
        while not self._stop():
            yield from self.poll()
            if once or not self._wait(poll):
                return

    def recover(self) -> Iterator[dict]:
        """Finish the items a stop or a crash left in ``processing/``."""
        for item in self._listing(self.root / "processing", "processing/"):
            if self._stop():
                return
            if item.is_dir() and not item.is_symlink():
                outcome = self.process(item)
                if outcome is not None:
                    yield outcome

    def poll(self) -> Iterator[dict]:
        """One look at the inbox: claim and process each ready item, time out stale ones."""
        for item in self._listing(self.root, "the inbox"):
            if self._stop():
                return
            name = item.name
            if name in STATE_DIRS or name.startswith("."):
                continue
            try:
                if item.is_symlink():
                    outcome = self._claim_and_fail(item, "refused: the item is a symbolic link")
                elif not item.is_dir():
                    continue
                else:
                    if name.endswith(".part"):
                        ready, why = False, "still named .part"
                    else:
                        ready, why = _readiness(item)
                    if ready:
                        outcome = self._claim_and_process(item)
                    else:
                        outcome = self._time_out(item, why)
            except (KeyboardInterrupt, SystemExit):
                raise
            except FileNotFoundError:  # it vanished, or another watcher took it
                continue
            except Exception as exc:  # it cannot be moved: the next look tries again
                self._notice(name, f"skipped for now: {_one_line(exc)}")
                continue
            if outcome is not None:
                yield outcome

    # -- one item --------------------------------------------------------------------------
    def process(self, item) -> dict | None:
        """Identify one claimed item (in ``processing/``) and move it to ``done/`` or ``failed/``.

        Returns
        -------
        dict or None
            What the CLI prints: for ``done`` the identification (``frameset``,
            ``decision``, ``threshold``, ``candidates``, ``event_id``, ...; ``resumed``
            when taken from a stored event) with ``status`` ``"done"``; for a failure
            ``frameset``, ``status`` ``"failed"`` and ``reason``. None when the watch was
            stopped while paused (the item stays in ``processing/``).
        """
        item = Path(item)
        delay = self.first_pause
        while True:
            try:
                return self._process_once(item)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:
                if not self._pausing(exc):
                    return self._fail_or_leave(item, _internal_reason(exc))
                self._notice(item.name, f"{_pause_reason(exc)}; retrying in {delay:g} s")
                if not self._wait(delay):
                    return None
                delay = min(2 * delay, self.max_pause)

    def _process_once(self, item: Path) -> dict:
        attempt = self._attempt(item)
        result_file = item / RESULT_FILE
        if result_file.is_file():  # written by this attempt (stale ones go at the claim)
            payload = json.loads(result_file.read_text())
        else:
            try:
                payload = self._identify(item, attempt)
            except Exception as exc:
                if _transient(exc):
                    raise
                return self._fail(item, _item_reason(exc))
            if payload.get("status") == "failed":  # a refusal stored before a stop
                return self._fail(item, payload["reason"])
            write_private_text(result_file, json.dumps(payload, indent=2))
        payload["status"] = "done"
        self._move(item, self.root / "done")
        return payload

    def _identify(self, item: Path, attempt: dict) -> dict:
        from capture import load_frameset
        from facebooth.booth._services import frameset_hash

        # With the rig: frames of another size are refused from their headers.
        try:
            content_hash = frameset_hash(load_frameset(item, rig=self.booth.rig))
        except (ValueError, OSError) as exc:
            message = str(exc).replace(f"{item}{os.sep}", "")
            raise _Unreadable(f"unreadable frame set: {message}") from exc
        since = dt.datetime.fromisoformat(attempt["started_at"])
        stored = _stored_event(self.booth.gallery, content_hash, since)
        if stored is not None and stored.kind == "failed_capture":
            return {"status": "failed", "reason": stored.reason or "capture refused"}
        if stored is not None:
            return {
                "frameset": item.name,
                "decision": stored.decision,
                "threshold": stored.threshold,
                "candidates": [{"subject": c.subject, "score": c.score} for c in stored.candidates],
                "event_id": stored.id,
                "resumed": True,
            }
        payload = self.booth.identify(item, top_k=self.top_k).to_dict()
        payload["frameset"] = item.name
        return payload

    def _attempt(self, item: Path) -> dict:
        """The item's attempt marker; a new one when there is none."""
        marker = item / ATTEMPT_FILE
        if not marker.is_file():  # claimed, but the marker was not written: nothing stored
            return _new_attempt(item)
        doc = json.loads(marker.read_text())
        if not (isinstance(doc, dict) and isinstance(doc.get("started_at"), str)):
            raise ValueError(f"{ATTEMPT_FILE} of {item.name} is not an attempt marker")
        dt.datetime.fromisoformat(doc["started_at"])  # a clear error when it is not a time
        return doc

    # -- claiming, failing, finishing ----------------------------------------------------------
    def _claim(self, item: Path) -> Path:
        """Mark a new attempt in ``item`` and move it to ``processing/``."""
        for name in WATCHER_FILES[1:]:  # an item copied back from done/ or failed/
            (item / name).unlink(missing_ok=True)
        _new_attempt(item)
        claimed = _free(self.root / "processing", item.name)
        os.replace(item, claimed)
        return claimed

    def _claim_and_process(self, item: Path) -> dict | None:
        try:
            claimed = self._claim(item)
        except FileNotFoundError:
            raise
        except OSError as exc:
            if not self._inbox_writable():
                raise
            return self._claim_and_fail(item, f"cannot write into the item: {_one_line(exc)}")
        return self.process(claimed)

    def _claim_and_fail(self, item: Path, reason: str) -> dict | None:
        claimed = _free(self.root / "processing", item.name)
        os.replace(item, claimed)
        return self._fail_or_leave(claimed, reason)

    def _time_out(self, item: Path, why: str) -> dict | None:
        age = self._clock() - _newest_change(item)
        if age <= self.incomplete_timeout:
            return None
        return self._claim_and_fail(
            item,
            f"incomplete: {why} for {age:.0f} s (incomplete_timeout {self.incomplete_timeout:g} s)",
        )

    def _fail(self, item: Path, reason: str) -> dict:
        reason = _one_line(reason)
        dest = _free_for_history(self.root / "failed", item.name)
        if item.is_symlink() or not item.is_dir():  # nothing is written through a link
            os.replace(item, dest)
            write_private_text(_beside(dest), reason + "\n")
        else:
            write_private_text(item / REASON_FILE, reason + "\n")
            os.replace(item, dest)
        return {"frameset": item.name, "status": "failed", "reason": reason}

    def _fail_or_leave(self, item: Path, reason: str) -> dict | None:
        """:meth:`_fail`; when even that fails, the item is left where it is (a restart
        tries it again) and the outcome says so."""
        delay = self.first_pause
        while True:
            try:
                return self._fail(item, reason)
            except (KeyboardInterrupt, SystemExit):
                raise
            except Exception as exc:
                if not self._pausing(exc):
                    return {
                        "frameset": item.name,
                        "status": "failed",
                        "reason": _one_line(
                            f"{reason}; left in {item.parent.name}/ ({type(exc).__name__}: {exc})"
                        ),
                    }
                self._notice(item.name, f"{_pause_reason(exc)}; retrying in {delay:g} s")
                if not self._wait(delay):
                    return None
                delay = min(2 * delay, self.max_pause)

    def _move(self, item: Path, dest_root: Path) -> Path:
        dest = _free_for_history(dest_root, item.name)
        os.replace(item, dest)
        return dest

    # -- pauses ------------------------------------------------------------------------------
    def _pausing(self, exc: BaseException) -> bool:
        """A gallery outage, or an inbox that cannot be written: wait and retry."""
        return _transient(exc) or (isinstance(exc, OSError) and not self._inbox_writable())

    def _inbox_writable(self) -> bool:
        probe = self.root / "processing" / f".probe-{uuid.uuid4().hex}"
        try:
            write_private_text(probe, "x" * 65536)  # some room too, not only an inode
            probe.unlink()
            return True
        except OSError:
            return False

    def _wait(self, seconds: float) -> bool:
        """Sleep ``seconds`` in short steps; False when told to stop meanwhile."""
        left = float(seconds)
        while left > 0:
            if self._stop():
                return False
            step = min(left, 0.25)
            self._sleep(step)
            left -= step
        return not self._stop()

    def _listing(self, folder: Path, what: str) -> list[Path]:
        """The sorted entries of ``folder``; waits (with backoff) while it cannot be read."""
        delay = self.first_pause
        while True:
            try:
                return sorted(folder.iterdir())
            except OSError as exc:
                self._notice(
                    what, f"cannot read {folder}: {_one_line(exc)}; retrying in {delay:g} s"
                )
                if not self._wait(delay):
                    return []
                delay = min(2 * delay, self.max_pause)


# -- helpers ----------------------------------------------------------------------------------
def _readiness(folder: Path) -> tuple[bool, str]:
    """Is ``folder`` complete? ``(True, "")``, or ``(False, what is missing)``.

    Only a ``frameset.json`` that is missing or not (yet) valid JSON, or a frame file it
    names that does not exist (yet), makes the item wait; anything else (not an object,
    too large, nested too deeply, bad paths) is left to the loader, which refuses it
    with a reason.
    """
    manifest = folder / "frameset.json"
    try:
        if manifest.is_symlink():  # not followed here: the loader says where it leads
            return True, ""
        if not manifest.is_file():
            return False, "no frameset.json"
        if manifest.stat().st_size > READY_MAX_MANIFEST_BYTES:
            return True, ""
        doc = json.loads(manifest.read_bytes().decode("utf-8"))
    except json.JSONDecodeError:
        return False, "frameset.json is not valid JSON"
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception:  # RecursionError, not UTF-8, unreadable: the loader says why
        return True, ""
    frames = doc.get("frames", []) if isinstance(doc, dict) else None
    if not isinstance(frames, list) or len(frames) > READY_MAX_FILES:
        return True, ""
    files = [r.get("file") for r in frames if isinstance(r, dict)]
    if isinstance(doc.get("dark"), dict):
        files.append(doc["dark"].get("file"))
    for f in files:
        if not isinstance(f, str) or "\0" in f:  # the loader refuses it
            return True, ""
        try:
            if not (folder / f).exists():
                return False, f"frame file {f[:60]!r} is missing"
        except (OSError, ValueError):  # a name no file system takes: the loader refuses it
            return True, ""
    return True, ""


def _newest_change(folder: Path) -> float:
    """The newest modification time of ``folder`` and what it holds (bounded walk)."""
    newest = folder.lstat().st_mtime
    stack, seen = [folder], 0
    while stack and seen < MAX_ITEM_ENTRIES:
        try:
            entries = os.scandir(stack.pop())
        except OSError:
            continue
        with entries:
            for entry in entries:
                seen += 1
                if seen > MAX_ITEM_ENTRIES:
                    break
                try:
                    st = entry.stat(follow_symlinks=False)
                    if entry.is_dir(follow_symlinks=False):
                        stack.append(Path(entry.path))
                except OSError:
                    continue
                newest = max(newest, st.st_mtime)
    return newest


def _new_attempt(item: Path) -> dict:
    attempt = {
        "attempt": uuid.uuid4().hex,
        "started_at": dt.datetime.now(dt.UTC).isoformat(),
    }
    write_private_text(item / ATTEMPT_FILE, json.dumps(attempt))
    return attempt


def _stored_event(gallery, content_hash: str, since: dt.datetime):
    """The newest identify or failed-capture event stored for ``content_hash`` at or after
    ``since``, or None.

    One query on the gallery's index of capture hashes, however many other events there
    are (with the event's candidates and the keys it needs: a fixed few more).
    """
    found = gallery.events(
        kind=("identify", "failed_capture"), capture_hash=content_hash, since=since, limit=1
    )
    return found[0] if found else None


def _transient(exc: BaseException) -> bool:
    """A lock or an outage of the gallery: ``exc`` or an explicit cause of it."""
    import sqlalchemy as sa

    import gallery_db

    # The gallery's one-line busy and unavailable errors (where this gallery_db has them).
    kinds = (sa.exc.OperationalError, sa.exc.InterfaceError) + tuple(
        getattr(gallery_db, name)
        for name in ("GalleryBusyError", "GalleryUnavailableError")
        if hasattr(gallery_db, name)
    )
    for _ in range(16):
        if exc is None:
            return False
        if isinstance(exc, kinds):
            return True
        if isinstance(exc, sa.exc.DBAPIError) and exc.connection_invalidated:
            return True
        exc = exc.__cause__
    return False


def _one_line(value, limit: int = MAX_REASON_CHARS) -> str:
    text = " ".join(str(value).split()) or type(value).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Unreadable(ValueError):
    """The frame set could not be loaded; the message says why."""


def _item_reason(exc: Exception) -> str:
    """Why an item failed: the loader's or the pipeline's message, else the exception."""
    if isinstance(exc, ValueError) and not isinstance(exc, UnicodeError):
        return _one_line(exc)  # CaptureRejected, _Unreadable, "no enrolled templates"...
    return _internal_reason(exc)


def _internal_reason(exc: BaseException) -> str:
    return f"could not process the item: {type(exc).__name__}: {_one_line(exc)}"


def _pause_reason(exc: BaseException) -> str:
    """One line for a pause: the driver's message, never the SQL or its parameters."""
    import sqlalchemy as sa

    if not _transient(exc):
        return f"inbox not writable ({type(exc).__name__}: {_one_line(exc, 200)})"
    cause = exc
    while cause is not None and not isinstance(cause, sa.exc.DBAPIError):
        cause = cause.__cause__
    if cause is None:  # the gallery's own one-line message
        return f"gallery unavailable ({_one_line(exc, 200)})"
    detail = str(cause.orig).strip().splitlines() if cause.orig is not None else []
    return f"gallery unavailable ({detail[0][:200] if detail else type(cause).__name__})"


def _free(folder: Path, name: str) -> Path:
    """``folder / name``, or ``name.1``, ``name.2``, ... when taken."""
    dest, n = folder / name, 0
    while dest.exists() or dest.is_symlink():
        n += 1
        dest = folder / f"{name}.{n}"
    return dest


def _beside(dest: Path) -> Path:
    """Where the reason of a failed item that is not a folder goes: ``<name>.reason.txt``."""
    return dest.with_name(f"{dest.name}.{REASON_FILE}")


def _free_for_history(folder: Path, name: str) -> Path:
    """``folder / name``, moving an earlier item of that name to ``name.<n>`` first."""
    dest = folder / name
    if dest.exists() or dest.is_symlink():
        old = _free(folder, name)
        os.replace(dest, old)
        if _beside(dest).exists():
            os.replace(_beside(dest), _beside(old))
    return dest
