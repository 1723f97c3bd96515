"""Reading files that may be hostile: bounded reads, paths kept inside a folder, strict JSON.

Frame sets, manifests and rig files come from booths, operators and inboxes; every reader
here refuses with a one-line ``ValueError`` (or ``FileNotFoundError`` / ``OSError``)
naming the file, what was expected and what came, before reading more than a bounded
number of bytes.
"""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path

MAX_JSON_DEPTH = 32
"""Deepest nesting of arrays and objects accepted in a JSON document."""

_MAX_INT_DIGITS = 20  # a JSON integer longer than this is refused (2**64 has 20 digits)


def open_regular(path: Path, what: str, *, follow: bool = True) -> int:
    """Open ``path`` for reading; refuse anything but a regular file (FIFO, device, folder).

    Opens without blocking (a FIFO would wait for a writer) and, with ``follow=False``,
    without following a symbolic link in the last component. Returns the descriptor.
    """
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0)
    if not follow:
        flags |= getattr(os, "O_NOFOLLOW", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {path}") from None
    except OSError as exc:
        raise OSError(f"{what} {path} cannot be opened: {exc.strerror}") from None
    try:
        mode = os.fstat(fd).st_mode
        if not stat.S_ISREG(mode):
            kind = (
                "a folder"
                if stat.S_ISDIR(mode)
                else "a FIFO"
                if stat.S_ISFIFO(mode)
                else "a device"
                if stat.S_ISCHR(mode) or stat.S_ISBLK(mode)
                else "a socket"
            )
            raise ValueError(f"{what} {path} must be a regular file; it is {kind}")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def read_fd(fd: int, limit: int, path: Path, what: str) -> bytes:
    """All bytes of the open file ``fd`` from its start, refusing more than ``limit``."""
    size = os.fstat(fd).st_size
    if size > limit:
        raise ValueError(f"{what} {path} is {size} bytes; at most {limit} bytes are read")
    os.lseek(fd, 0, os.SEEK_SET)
    chunks, total = [], 0
    while total <= limit:
        chunk = os.read(fd, min(1 << 20, limit + 1 - total))
        if not chunk:
            break
        chunks.append(chunk)
        total += len(chunk)
    if total > limit:  # the file grew while it was read
        raise ValueError(f"{what} {path} holds more than {limit} bytes")
    return b"".join(chunks)


def read_bounded(path: Path, limit: int, what: str, *, follow: bool = True) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them."""
    fd = open_regular(path, what, follow=follow)
    try:
        return read_fd(fd, limit, path, what)
    finally:
        os.close(fd)


def inside(folder: Path, name, what: str, where: str) -> Path:
    """The real path of ``name`` (a relative path) inside the resolved ``folder``.

    Refuses absolute paths, ``..`` components and symbolic links that lead out of
    ``folder``; a missing file gives ``FileNotFoundError``.

    Parameters
    ----------
    folder : Path
        The folder, already resolved (``Path.resolve()``).
    name : str
        The path as written in the document.
    what : str
        What the path names (``"frame image"``), for messages.
    where : str
        The document and field that hold the path, for messages.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"{where}: must be a non-empty relative path; got {name!r}")
    try:
        name.encode("utf-8", "surrogateescape")
    except UnicodeError:
        raise ValueError(f"{where}: path {name!r} is not encodable as a file name") from None
    if "\x00" in name:
        raise ValueError(f"{where}: path {name!r} holds a NUL character")
    rel = Path(name)
    if rel.is_absolute() or rel.anchor:
        raise ValueError(f"{where}: must be a path relative to {folder}; got absolute {name!r}")
    if ".." in rel.parts:
        raise ValueError(f"{where}: must stay inside {folder}; got {name!r} (with '..')")
    candidate = folder / rel
    try:
        real = candidate.resolve(strict=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} not found: {candidate}") from None
    except (OSError, RuntimeError) as exc:  # a symbolic link loop, a name too long
        raise ValueError(f"{where}: path {name!r} cannot be resolved ({exc})") from None
    if not real.is_relative_to(folder):
        raise ValueError(
            f"{where}: {name!r} is a symbolic link leading outside {folder} (to {real})"
        )
    return real


class _Refused(Exception):
    """A JSON value the strict parser refuses (raised from its hooks)."""


def _no_duplicates(pairs):
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise _Refused(f"duplicate keys {dup}")
    return dict(pairs)


def _refuse_constant(name):
    raise _Refused(f"{name} is not a number JSON allows")


def _bounded_int(text):
    if len(text.lstrip("-")) > _MAX_INT_DIGITS:
        raise _Refused(f"integer of {len(text)} digits is too large")
    return int(text)


def _finite_float(text):
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"number {text[:32]} is out of range")
    return value


def json_depth(value) -> int:
    """Nesting depth of a parsed JSON value (0 for a scalar), without recursion."""
    depth, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, dict):
            items = item.values()
        elif isinstance(item, list):
            items = item
        else:
            continue
        depth = max(depth, level)
        if level > MAX_JSON_DEPTH:
            return depth
        stack.extend((v, level + 1) for v in items)
    return depth


def parse_json(raw: bytes, where: str):
    """Parse ``raw`` as strict JSON: UTF-8, no NaN or infinities, no duplicate keys, no
    integers of more than 20 digits, nesting at most :data:`MAX_JSON_DEPTH` deep."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"{where}: not UTF-8 text (invalid byte at offset {exc.start})") from None
    try:
        doc = json.loads(
            text,
            object_pairs_hook=_no_duplicates,
            parse_constant=_refuse_constant,
            parse_int=_bounded_int,
            parse_float=_finite_float,
        )
    except json.JSONDecodeError as exc:
        raise ValueError(f"{where}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except _Refused as exc:
        raise ValueError(f"{where}: not valid JSON for facebooth ({exc})") from None
    except RecursionError:
        raise ValueError(
            f"{where}: JSON nested too deeply (at most {MAX_JSON_DEPTH} levels are read)"
        ) from None
    if json_depth(doc) > MAX_JSON_DEPTH:
        raise ValueError(
            f"{where}: JSON nested too deeply (at most {MAX_JSON_DEPTH} levels are read)"
        )
    return doc


def check_text(value, where: str, *, max_length: int = 256) -> str:
    """``value`` as a label: a non-empty string without control characters."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"{where} must be a non-empty string; got {_kind(value)}")
    if len(value) > max_length:
        raise ValueError(f"{where} must be at most {max_length} characters; got {len(value)}")
    if not value.isprintable():
        raise ValueError(f"{where} must be printable text; got {value[:40]!r}")
    try:
        value.encode("utf-8")
    except UnicodeError:
        raise ValueError(f"{where} must be valid Unicode text; got {value[:40]!r}") from None
    return value


def _kind(value) -> str:
    if isinstance(value, str):
        return repr(value[:40])
    if isinstance(value, bool | int | float) or value is None:
        return repr(value)
    return type(value).__name__
