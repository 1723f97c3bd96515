"""``facebooth watch INBOX_DIR``: identify walkers as the booth drops their frame sets.

A frame set is a folder ``INBOX_DIR/<name>/`` whose ``frameset.json`` names only files
that exist (the booth should write ``<name>.part`` and rename it when complete; names
starting with ``.`` or ending in ``.part`` are ignored). Each is claimed by moving it to
``processing/``, identified, and moved to ``done/`` (with ``result.json``) or to
``failed/`` (with ``reason.txt``). One JSON line per walker goes to stdout.

Stopping and restarting loses and repeats nothing: a frame set left in ``processing/``
is finished from its ``result.json`` or from the identify event already stored for its
content hash, and processed again only when neither exists.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

from facebooth._command import add_command, float_in
from facebooth._errors import UsageError
from facebooth.cli._context import add_booth_flags, booth_from_args

STATE_DIRS = ("processing", "done", "failed")


def register(subparsers) -> None:
    p = add_command(subparsers, "watch", run, "identify frame sets dropped into a folder", __doc__)
    p.add_argument("inbox", metavar="INBOX_DIR", help="folder the booth drops frame sets into")
    p.add_argument("--top", type=int, default=5, help="candidates per walker (default 5)")
    p.add_argument(
        "--poll",
        type=float_in(0, lo_open=True),
        default=1.0,
        help="seconds between looks at the inbox (default 1)",
    )
    p.add_argument("--once", action="store_true", help="process what is there, then exit")
    add_booth_flags(p)


def _ready(folder: Path) -> bool:
    manifest = folder / "frameset.json"
    if not manifest.is_file():
        return False
    try:
        doc = json.loads(manifest.read_text())
    except (OSError, json.JSONDecodeError):
        return False  # still being written; the next look decides
    files = [r.get("file") for r in doc.get("frames", []) if isinstance(r, dict)]
    if isinstance(doc.get("dark"), dict):
        files.append(doc["dark"].get("file"))
    return all(isinstance(f, str) and (folder / f).is_file() for f in files)


def _write_json(path: Path, payload) -> None:
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(payload, indent=2))
    os.replace(tmp, path)


def _finish(item: Path, dest_root: Path) -> Path:
    dest = dest_root / item.name
    if dest.exists():  # a frame set of the same name was processed before: keep both
        dest = dest_root / f"{item.name}.{int(time.time() * 1000)}"
    os.replace(item, dest)
    return dest


def _emit(payload) -> None:
    print(json.dumps(payload), flush=True)


def _process(booth, item: Path, top: int, root: Path) -> None:
    from capture import load_frameset
    from facebooth.booth import CaptureRejected
    from facebooth.booth._services import frameset_hash

    result_file = item / "result.json"
    if not result_file.is_file():
        # The event may be stored while result.json is not (stopped in between).
        try:
            content_hash = frameset_hash(load_frameset(item))
        except (OSError, ValueError) as exc:
            (item / "reason.txt").write_text(f"unreadable frame set: {exc}\n")
            _emit(
                {
                    "frameset": item.name,
                    "status": "failed",
                    "reason": f"unreadable frame set: {exc}",
                }
            )
            _finish(item, root / "failed")
            return
        stored = [
            e
            for e in booth.gallery.events(kind="identify", limit=500)
            if e.capture_hash == content_hash
        ]
        if stored:
            e = stored[0]
            payload = {
                "frameset": item.name,
                "decision": e.decision,
                "threshold": e.threshold,
                "candidates": [{"subject": c.subject, "score": c.score} for c in e.candidates],
                "event_id": e.id,
                "resumed": True,
            }
        else:
            try:
                payload = booth.identify(item, top_k=top).to_dict()
            except (CaptureRejected, ValueError) as exc:
                (item / "reason.txt").write_text(f"{exc}\n")
                _emit({"frameset": item.name, "status": "failed", "reason": str(exc)})
                _finish(item, root / "failed")
                return
            payload["frameset"] = item.name
        _write_json(result_file, payload)
    payload = json.loads(result_file.read_text())
    payload["status"] = "done"
    _emit(payload)
    _finish(item, root / "done")


def run(args) -> int:
    root = Path(args.inbox)
    if not root.is_dir():
        raise UsageError(f"INBOX_DIR {root} is not a folder")
    for name in STATE_DIRS:
        (root / name).mkdir(exist_ok=True)
    stop = {"now": False}

    def _stop(signum, frame):  # finish the walker in hand, then leave
        stop["now"] = True

    previous = signal.signal(signal.SIGTERM, _stop)
    try:
        with booth_from_args(args) as booth:
            for item in sorted((root / "processing").iterdir()):  # left over from a stop
                if item.is_dir():
                    _process(booth, item, args.top, root)
            while not stop["now"]:
                waiting = sorted(
                    p
                    for p in root.iterdir()
                    if p.is_dir()
                    and p.name not in STATE_DIRS
                    and not p.name.startswith(".")
                    and not p.name.endswith(".part")
                    and _ready(p)
                )
                for item in waiting:
                    if stop["now"]:
                        break
                    claimed = root / "processing" / item.name
                    if claimed.exists():  # another watcher holds one of that name: keep both
                        claimed = root / "processing" / f"{item.name}.{int(time.time() * 1000)}"
                    os.replace(item, claimed)
                    _process(booth, claimed, args.top, root)
                if args.once:
                    break
                time.sleep(args.poll)
    finally:
        signal.signal(signal.SIGTERM, previous)
    return 0
