"""API keys of the service: created once (the secret shown once), stored hashed, revoked.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`).

A key reads ``fbk_<key id>_<secret>``: the key id (12 hex digits) is public (``keys list``
shows it, audit rows name it) and finds the row; the secret (32 random bytes, URL-safe
base64) is stored only as its argon2id hash (argon2-cffi's RFC 9106 low-memory
parameters), so a copy of the gallery does not hand out working keys. Verifying a hash
costs tens of milliseconds by design: a gallery remembers the keys it has verified (by
the SHA-256 of the presented key, in memory only) and checks only the revocation on later
requests, which is one indexed read.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import re
import secrets
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from _checks import check_option
from gallery_db._errors import GalleryError, NotFoundError
from gallery_db._models import ApiKey
from gallery_db._records import check_name
from gallery_db._store import Store, now

API_ROLES = ("booth", "operator", "auditor")
"""What a key may do: ``booth`` submits captures and reads its own decisions; ``operator``
enrols, deletes and browses; ``auditor`` reads events and the audit log, no biometric data."""

KEY_PREFIX = "fbk_"
_KEY = re.compile(r"^fbk_([0-9a-f]{12})_([A-Za-z0-9_-]{43})$")


class ApiKeyError(GalleryError):
    """A presented API key is malformed, unknown, wrong or revoked (one line, no secret)."""


@dataclass(frozen=True)
class ApiKeyInfo:
    """A stored API key without its secret.

    Attributes
    ----------
    key_id : str
        The public part of the key (12 hex digits).
    name : str
        Who holds it; for a ``booth`` key, the booth id recorded in its events.
    role : {"booth", "operator", "auditor"}
    created_at, revoked_at : datetime
        ``revoked_at`` is None while the key is valid.
    """

    key_id: str
    name: str
    role: str
    created_at: dt.datetime
    revoked_at: dt.datetime | None

    @property
    def revoked(self) -> bool:
        return self.revoked_at is not None


@dataclass(frozen=True)
class CreatedApiKey:
    """A new API key: ``key`` is the whole secret key, shown this once and never stored."""

    key: str
    info: ApiKeyInfo


def _info(row: ApiKey) -> ApiKeyInfo:
    return ApiKeyInfo(row.key_id, row.name, row.role, row.created_at, row.revoked_at)


def _hasher():
    # argon2-cffi is imported when a key is made or checked, so that opening a gallery
    # for anything else stays quick.
    from argon2 import PasswordHasher

    return PasswordHasher()  # argon2id, RFC 9106 low-memory profile


def _digest(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


class ApiKeys(Store):
    """Create, list, revoke and check the service's API keys."""

    def create_api_key(self, name: str, role: str) -> CreatedApiKey:
        """Create a key for ``name`` with ``role``; the returned ``key`` is shown once.

        Parameters
        ----------
        name : str
            Who holds it (1 to 64 characters, letters, digits and ``._:+-``); a booth key's
            name is the booth id of its events.
        role : {"booth", "operator", "auditor"}
        """
        check_name("name", name)
        check_option("role", role, API_ROLES)
        key_id = secrets.token_hex(6)
        key = f"{KEY_PREFIX}{key_id}_{secrets.token_urlsafe(32)}"
        secret_hash = _hasher().hash(key)

        def work(s: Session) -> ApiKeyInfo:
            row = ApiKey(
                key_id=key_id, name=name, role=role, secret_hash=secret_hash, created_at=now()
            )
            s.add(row)
            s.flush()
            return _info(row)

        return CreatedApiKey(key, self._write("creating an API key", work))

    def api_keys(self, *, include_revoked: bool = True) -> list[ApiKeyInfo]:
        """Every API key (without secrets), oldest first."""
        query = select(ApiKey).order_by(ApiKey.created_at, ApiKey.id)
        if not include_revoked:
            query = query.where(ApiKey.revoked_at.is_(None))
        with self._read("listing API keys") as s:
            return [_info(r) for r in s.scalars(query)]

    def revoke_api_key(self, key_id: str) -> ApiKeyInfo:
        """Revoke the key ``key_id`` (from then on refused); revoking it again changes nothing.

        Raises
        ------
        NotFoundError
            No key has this id.
        """
        if not isinstance(key_id, str) or not re.fullmatch(r"[0-9a-f]{12}", key_id):
            raise ValueError(f"key_id must be 12 hex digits (see `keys list`); got {key_id!r}")

        def work(s: Session) -> ApiKeyInfo:
            row = s.scalars(select(ApiKey).where(ApiKey.key_id == key_id)).one_or_none()
            if row is None:
                raise NotFoundError(f"no API key {key_id} in the gallery")
            if row.revoked_at is None:
                row.revoked_at = now()
                s.flush()
            return _info(row)

        return self._write("revoking an API key", work)

    def authenticate_api_key(self, key: str) -> ApiKeyInfo:
        """The stored key that ``key`` is; :class:`ApiKeyError` when it is not a valid one.

        Malformed, unknown, wrong and revoked keys are refused with one line that names
        at most the key id, never the secret.
        """
        match = _KEY.match(key) if isinstance(key, str) else None
        if match is None:
            raise ApiKeyError("the API key is malformed (expected fbk_<key id>_<secret>)")
        key_id = match.group(1)
        with self._read("checking an API key") as s:
            row = s.scalars(select(ApiKey).where(ApiKey.key_id == key_id)).one_or_none()
            info = None if row is None else _info(row)
            secret_hash = None if row is None else row.secret_hash
        if info is None:
            raise ApiKeyError(f"API key {key_id} is unknown")
        if info.revoked:
            raise ApiKeyError(f"API key {key_id} was revoked")
        verified = self.__dict__.setdefault("_verified_keys", {})
        digest = _digest(key)
        if verified.get(key_id) != digest:
            from argon2.exceptions import InvalidHashError, VerificationError

            try:
                _hasher().verify(secret_hash, key)
            except (VerificationError, InvalidHashError):
                raise ApiKeyError(f"API key {key_id} is wrong") from None
            verified[key_id] = digest
        return info
