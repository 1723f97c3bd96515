"""Encryption at rest: the master key, per-subject data keys, AES-GCM sealing.

Every subject has its own random 256-bit data key. Its templates, its name, its capture
hashes and source paths, and the files the gallery keeps for it are sealed with
AES-GCM under that key, with a random 96-bit nonce per sealing and associated data that
binds the ciphertext to its row (gallery id, subject row id, template id, kind, version,
shape), so a blob copied into another row or another gallery does not open. The data
keys are stored wrapped (AES-GCM again) under the gallery's master key, with the master
key's id, in the ``data_key`` table. Erasing a subject deletes its data key: whatever a
free page, a write-ahead-log segment, a backup or a replica still holds of it is
ciphertext nobody can open any more (crypto-shredding).

The master key is 32 random bytes, from ``FACEBOOTH_MASTER_KEY`` (base64 or hex) or
from the gallery's key file ``<key dir>/<gallery id>.key`` (created 0600; the key dir is
``FACEBOOTH_KEY_DIR``, else ``$XDG_CONFIG_HOME/facebooth/keys``, else
``~/.config/facebooth/keys``). The gallery id is random, kept in the gallery's settings,
so that a key file names the gallery it belongs to. The key file is never inside the
gallery and must be backed up apart from it: without it, nothing biometric can be read.

Content hashes are looked up (duplicate captures) by a keyed token, HMAC-SHA256 under
the gallery's index key (a data key of no subject), not by the hash itself.

A failed-capture event's reason and source path are sealed too: under the data key of
the subject it is linked to (so that erasing the subject shreds them), else under the
gallery's events key (another data key of no subject, purpose ``"events"``).
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import os
import secrets
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import AESGCM

from gallery_db._errors import GalleryError, KeyUnavailableError

MASTER_KEY_ENV = "FACEBOOTH_MASTER_KEY"
"""Environment variable that may hold the master key (base64 or hex of 32 bytes)."""

NEW_MASTER_KEY_ENV = "FACEBOOTH_NEW_MASTER_KEY"
"""Environment variable holding the new master key when ``rotate`` re-wraps under an env key."""

KEY_DIR_ENV = "FACEBOOTH_KEY_DIR"
"""Environment variable naming the folder of key files."""

GALLERY_ID_SETTING = "encryption:gallery_id"
MASTER_KEY_ID_SETTING = "encryption:master_key_id"

KEY_BYTES = 32
NONCE_BYTES = 12
_FORMAT = b"\x01"  # first byte of every sealed value: format version 1 (AES-256-GCM)
FILE_MAGIC = b"FBSEAL1\n"
"""First bytes of every file the gallery keeps sealed."""


class KeyFileCreatedWarning(UserWarning):
    """A new key file was created for a gallery: where it is, and that it must be backed up.

    Library code does not print: the command line shows this warning's message as one
    line; other callers see it as a normal Python warning.
    """


def key_dir() -> Path:
    """The folder of key files: ``FACEBOOTH_KEY_DIR``, else the user's config folder."""
    env = os.environ.get(KEY_DIR_ENV)
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or Path.home() / ".config"
    return Path(base).expanduser() / "facebooth" / "keys"


def key_file(gallery_id: str) -> Path:
    """The key file of the gallery with id ``gallery_id``."""
    return key_dir() / f"{gallery_id}.key"


def new_gallery_id() -> str:
    """A random gallery id (32 hex digits)."""
    return secrets.token_hex(16)


@dataclass(frozen=True)
class MasterKey:
    """A master key, its id (a fingerprint that reveals nothing of it) and where it came from.

    ``repr`` never shows the key.
    """

    key: bytes = field(repr=False)
    source: str

    def __post_init__(self):
        if not isinstance(self.key, bytes) or len(self.key) != KEY_BYTES:
            raise ValueError(f"a master key must be {KEY_BYTES} bytes")

    @property
    def key_id(self) -> str:
        """16 hex digits: HMAC-SHA256 of a fixed label under the key (tells keys apart)."""
        return hmac.new(self.key, b"facebooth master key id", hashlib.sha256).hexdigest()[:16]

    @classmethod
    def generate(cls, source: str) -> MasterKey:
        return cls(secrets.token_bytes(KEY_BYTES), source)


def parse_key(text: str, where: str) -> bytes:
    """32 key bytes from base64 (standard or URL-safe) or 64 hex digits; one-line error naming ``where``."""
    lines = [
        line.strip()
        for line in str(text).splitlines()
        if line.strip() and not line.lstrip().startswith("#")
    ]
    value = lines[0] if len(lines) == 1 else ""
    key = None
    if len(value) == 2 * KEY_BYTES:
        try:
            key = bytes.fromhex(value)
        except ValueError:
            key = None
    if key is None:
        try:
            key = base64.b64decode(value.replace("-", "+").replace("_", "/"), validate=True)
        except (binascii.Error, ValueError):
            key = None
    if key is None or len(key) != KEY_BYTES:
        # never echo the text: it may be a key with one character wrong
        raise KeyUnavailableError(
            f"{where} must hold one master key of {KEY_BYTES} bytes in base64 or hex "
            f"({len(value)} characters found, none shown)"
        )
    return key


def format_key(key: bytes) -> str:
    return base64.urlsafe_b64encode(key).decode()


def env_master_key(variable: str = MASTER_KEY_ENV) -> MasterKey | None:
    """The master key in environment ``variable``, or None when it is unset or empty."""
    text = os.environ.get(variable)
    if not text:
        return None
    return MasterKey(parse_key(text, variable), variable)


def read_key_file(path: Path) -> MasterKey:
    """The master key in ``path``; refuses a file that others may read."""
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise KeyUnavailableError(
            f"cannot read the key file {path}: {exc.strerror or exc}"
        ) from None
    if mode & 0o077:
        raise KeyUnavailableError(
            f"the key file {path} may be read by others (mode {mode & 0o777:o}); "
            f"make it private with `chmod 600 {path}`"
        )
    return MasterKey(parse_key(text, f"the key file {path}"), str(path))


def write_key_file(path: Path, key: MasterKey, gallery_id: str, *, replace: bool = False) -> Path:
    """Write ``key`` to ``path`` (0600, folder 0700), atomically; refuse an existing file unless ``replace``."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    if path.exists() and not replace:
        raise GalleryError(f"the key file {path} exists already; it is not overwritten")
    text = (
        f"# facebooth master key of gallery {gallery_id} (key id {key.key_id}).\n"
        "# Back it up apart from the gallery: without it nothing biometric can be read.\n"
        f"{format_key(key.key)}\n"
    )
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        _write_synced(fd, text.encode())
        if replace:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # fails if another process created it meanwhile
            os.unlink(tmp)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# -- sealing ------------------------------------------------------------------------------------


def aad(*parts) -> bytes:
    """Associated data from ``parts``: each part's text, length-prefixed (no ambiguity)."""
    out = bytearray(b"facebooth/v1")
    for p in parts:
        b = str(p).encode()
        out += len(b).to_bytes(4, "big") + b
    return bytes(out)


def seal(key: bytes, plaintext: bytes, associated: bytes) -> bytes:
    """``format byte || nonce || AES-GCM ciphertext and tag`` of ``plaintext``."""
    nonce = secrets.token_bytes(NONCE_BYTES)
    return _FORMAT + nonce + AESGCM(key).encrypt(nonce, bytes(plaintext), associated)


def unseal(key: bytes, blob: bytes, associated: bytes, what: str) -> bytes:
    """Open a value sealed by :func:`seal`; :class:`KeyUnavailableError` naming ``what`` if it does not open."""
    blob = bytes(blob)
    if len(blob) < 1 + NONCE_BYTES + 16 or blob[:1] != _FORMAT:
        raise KeyUnavailableError(f"{what} is not sealed data of this version")
    try:
        return AESGCM(key).decrypt(blob[1 : 1 + NONCE_BYTES], blob[1 + NONCE_BYTES :], associated)
    except InvalidTag:
        raise KeyUnavailableError(
            f"{what} does not open with its key (wrong key, or the data was altered or moved)"
        ) from None


def new_data_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def wrap_aad(gallery_id: str, purpose: str, subject_pk) -> bytes:
    return aad("data-key", gallery_id, purpose, "" if subject_pk is None else subject_pk)


def content_token(index_key: bytes, content_hash: str) -> str:
    """The keyed token stored (and looked up) instead of a capture's content hash."""
    digest = hmac.new(index_key, content_hash.encode(), hashlib.sha256).hexdigest()
    return f"t1:{digest}"


def seal_file_bytes(key: bytes, data: bytes, associated: bytes) -> bytes:
    return FILE_MAGIC + seal(key, data, associated)


def is_sealed_file(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(len(FILE_MAGIC)) == FILE_MAGIC


def _write_synced(fd: int, data: bytes) -> None:
    """Write ``data`` to the open file ``fd`` (made 0600 whatever the umask), close, fsync."""
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` created 0600 (exclusive: the temporary files are new)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        _write_synced(fd, data)
    except BaseException:
        path.unlink(missing_ok=True)
        raise


# -- what each sealed value is bound to ---------------------------------------------------------


def template_aad(gallery_id: str, subject_pk, template_id, kind, version, shape) -> bytes:
    return aad("template", gallery_id, subject_pk, template_id, kind, version, list(shape))


def name_aad(gallery_id: str, subject_pk) -> bytes:
    return aad("name", gallery_id, subject_pk)


def capture_aad(gallery_id: str, subject_pk, capture_id) -> bytes:
    return aad("capture", gallery_id, subject_pk, capture_id)


def file_aad(gallery_id: str, subject_pk, capture_id, role) -> bytes:
    return aad("file", gallery_id, subject_pk, capture_id, role)


EVENTS_PURPOSE = "events"
"""The ``data_key.purpose`` of the gallery's events key (a data key of no subject)."""


def event_aad(gallery_id: str, owner, event_id) -> bytes:
    """Associated data of an event's sealed fields; ``owner`` is a subject row id or ``"events"``."""
    return aad("event", gallery_id, owner, event_id)


def resolve_master_key(gallery_id: str, expected_id: str | None) -> tuple[MasterKey | None, str]:
    """The gallery's master key and where it came from, or None and the one-line reason.

    ``FACEBOOTH_MASTER_KEY`` first, else the key file of ``gallery_id`` (or the
    ``.new`` file that an interrupted rotation left, when its key is the gallery's).
    A key whose id is not ``expected_id`` is refused.
    """
    try:
        env = env_master_key()
    except KeyUnavailableError as exc:
        return None, str(exc)
    if env is not None:
        if expected_id is not None and env.key_id != expected_id:
            return None, (
                f"{MASTER_KEY_ENV} is not this gallery's master key (key id {env.key_id}; "
                f"the gallery's data keys are wrapped under key id {expected_id})"
            )
        return env, MASTER_KEY_ENV
    path = key_file(gallery_id)
    # Another booth's erasure or rotation may be swapping the key file right now (the
    # database already names the new key, the file is renamed a moment later): look
    # again a few times before giving up.
    for pause in _SWAP_PAUSES_S:
        found, reason = _key_from_files(path, expected_id)
        if found is not None or pause is None:
            return found, reason
        time.sleep(pause)
    raise AssertionError("unreachable")  # the last pause is None


_SWAP_PAUSES_S = (0.02, 0.05, 0.1, 0.2, 0.5, None)


def _key_from_files(path: Path, expected_id: str | None) -> tuple[MasterKey | None, str]:
    """The key in ``path`` or its ``.new`` file whose id is ``expected_id``, or the reason."""
    try:
        candidates = [p for p in (path, pending_key_file(path)) if p.exists()]
    except OSError as exc:  # a key folder we may not enter
        return None, f"cannot look for the key file {path}: {exc.strerror or exc}"
    if not candidates:
        return None, (
            f"{MASTER_KEY_ENV} is unset and there is no key file {path} "
            f"(restore it from its backup, or set {KEY_DIR_ENV} to its folder)"
        )
    problems = []
    for p in candidates:
        try:
            key = read_key_file(p)
        except KeyUnavailableError as exc:
            problems.append(str(exc))
            continue
        if expected_id is None or key.key_id == expected_id:
            return key, str(p)
        problems.append(
            f"the key file {p} holds key id {key.key_id}, not the gallery's {expected_id}"
        )
    return None, "; ".join(problems)


def pending_key_file(path: Path) -> Path:
    """Where ``rotate`` writes the new key before the database is re-wrapped."""
    return path.with_name(path.name + ".new")
