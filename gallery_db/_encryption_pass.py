"""The encryption pass of schema revision 0004: seal a plaintext gallery (and open it again).

Run by the migration inside the upgrade's transaction, one subject at a time (bounded
memory): it gives the gallery its id and master key (``FACEBOOTH_MASTER_KEY``, else a new
key file, see :mod:`gallery_db._keys`), a data key per subject, and seals every template,
name, capture hash and source path, and every stored file. Stored files are sealed into
new 0600 files beside them, which replace the plaintext ones only after the transaction
commits (``hooks.after_commit``); a rolled-back upgrade removes them and any key file it
created (``hooks.on_rollback``), so a failed upgrade leaves the gallery as it was.

Core SQL on table stubs, not the ORM models: a migration must keep working when the
models move on.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

import sqlalchemy as sa

from gallery_db import _keys
from gallery_db._errors import KeyUnavailableError
from gallery_db._models import UTCDateTime

_setting = sa.table(
    "setting",
    sa.column("key", sa.String),
    sa.column("value", sa.JSON),
    sa.column("updated_at", UTCDateTime()),
)
_data_key = sa.table(
    "data_key",
    sa.column("id", sa.Integer),
    sa.column("subject_id", sa.Integer),
    sa.column("purpose", sa.String),
    sa.column("master_key_id", sa.String),
    sa.column("wrapped", sa.LargeBinary),
    sa.column("created_at", UTCDateTime()),
)
_subject = sa.table(
    "subject",
    sa.column("id", sa.Integer),
    sa.column("display_name", sa.String),
    sa.column("sealed_name", sa.LargeBinary),
)
_capture = sa.table(
    "capture",
    sa.column("id", sa.Integer),
    sa.column("subject_id", sa.Integer),
    sa.column("content_hash", sa.String),
    sa.column("source_path", sa.String),
    sa.column("sealed", sa.LargeBinary),
)
_template = sa.table(
    "template",
    sa.column("id", sa.Integer),
    sa.column("capture_id", sa.Integer),
    sa.column("kind", sa.String),
    sa.column("version", sa.String),
    sa.column("shape", sa.JSON),
    sa.column("data", sa.LargeBinary),
)
_capture_file = sa.table(
    "capture_file",
    sa.column("id", sa.Integer),
    sa.column("capture_id", sa.Integer),
    sa.column("role", sa.String),
    sa.column("path", sa.String),
)

_CHUNK = 200


@dataclass
class Hooks:
    """What to do once the upgrade's transaction committed, or was rolled back."""

    after_commit: list = field(default_factory=list)
    on_rollback: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


def hooks_of(config) -> Hooks:
    """The hooks that :func:`gallery_db._engine.upgrade` runs (kept in the Alembic config)."""
    return config.attributes.setdefault("facebooth_hooks", Hooks())


def _now():
    import datetime as dt

    return dt.datetime.now(dt.UTC)


def _subjects(connection):
    last = 0
    while True:
        rows = connection.execute(
            sa.select(_subject.c.id, _subject.c.display_name, _subject.c.sealed_name)
            .where(_subject.c.id > last)
            .order_by(_subject.c.id)
            .limit(_CHUNK)
        ).all()
        if not rows:
            return
        yield from rows
        last = rows[-1][0]


def _stage_file(path: Path, data: bytes, hooks: Hooks) -> None:
    """Write ``data`` beside ``path`` (0600); it replaces ``path`` after the commit."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.sealing")
    _keys.write_private(tmp, data)
    hooks.on_rollback.append(lambda: tmp.unlink(missing_ok=True))
    hooks.after_commit.append(lambda: os.replace(tmp, path))


def tighten_sqlite_modes(connection) -> None:
    """Make a SQLite gallery's file and its WAL/SHM files 0600 (owner only)."""
    if connection.dialect.name != "sqlite":
        return
    database = connection.engine.url.database
    if not database or database == ":memory:":
        return
    for suffix in ("", "-wal", "-shm", "-journal"):
        p = Path(database + suffix)
        if p.exists():
            os.chmod(p, 0o600)


def encrypt_gallery(connection, hooks: Hooks) -> None:
    """Give the gallery its id, master key and data keys, and seal everything biometric."""
    gallery_id = _keys.new_gallery_id()
    master = _keys.env_master_key()
    if master is None:
        path = _keys.key_file(gallery_id)
        master = _keys.MasterKey.generate(str(path))
        _keys.write_key_file(path, master, gallery_id)
        hooks.on_rollback.append(lambda: path.unlink(missing_ok=True))
        hooks.warnings.append(
            f"created the gallery's master key file {path} (0600); back it up apart from "
            "the gallery: without it the gallery's templates cannot be read"
        )
    now = _now()
    connection.execute(
        sa.insert(_setting),
        [
            {"key": _keys.GALLERY_ID_SETTING, "value": gallery_id, "updated_at": now},
            {"key": _keys.MASTER_KEY_ID_SETTING, "value": master.key_id, "updated_at": now},
        ],
    )
    index_key = _keys.new_data_key()
    connection.execute(
        sa.insert(_data_key).values(
            subject_id=None,
            purpose="index",
            master_key_id=master.key_id,
            wrapped=_keys.seal(master.key, index_key, _keys.wrap_aad(gallery_id, "index", None)),
            created_at=now,
        )
    )
    for subject_pk, name, _ in list(_subjects(connection)):
        dek = _keys.new_data_key()
        connection.execute(
            sa.insert(_data_key).values(
                subject_id=subject_pk,
                purpose="subject",
                master_key_id=master.key_id,
                wrapped=_keys.seal(
                    master.key, dek, _keys.wrap_aad(gallery_id, "subject", subject_pk)
                ),
                created_at=now,
            )
        )
        sealed_name = (
            None
            if name is None
            else _keys.seal(dek, name.encode(), _keys.name_aad(gallery_id, subject_pk))
        )
        connection.execute(
            sa.update(_subject)
            .where(_subject.c.id == subject_pk)
            .values(display_name=None, sealed_name=sealed_name)
        )
        captures = connection.execute(
            sa.select(_capture.c.id, _capture.c.content_hash, _capture.c.source_path).where(
                _capture.c.subject_id == subject_pk
            )
        ).all()
        for capture_id, content_hash, source_path in captures:
            plain = json.dumps({"content_hash": content_hash, "source_path": source_path})
            connection.execute(
                sa.update(_capture)
                .where(_capture.c.id == capture_id)
                .values(
                    content_hash=_keys.content_token(index_key, content_hash),
                    source_path=None,
                    sealed=_keys.seal(
                        dek, plain.encode(), _keys.capture_aad(gallery_id, subject_pk, capture_id)
                    ),
                )
            )
            templates = connection.execute(
                sa.select(
                    _template.c.id,
                    _template.c.kind,
                    _template.c.version,
                    _template.c.shape,
                    _template.c.data,
                ).where(_template.c.capture_id == capture_id)
            ).all()
            for template_id, kind, version, shape, data in templates:
                associated = _keys.template_aad(
                    gallery_id, subject_pk, template_id, kind, version, shape
                )
                connection.execute(
                    sa.update(_template)
                    .where(_template.c.id == template_id)
                    .values(data=_keys.seal(dek, data, associated))
                )
            files = connection.execute(
                sa.select(_capture_file.c.role, _capture_file.c.path).where(
                    _capture_file.c.capture_id == capture_id
                )
            ).all()
            for role, path in files:
                p = Path(path)
                if not p.is_file() or _keys.is_sealed_file(p):
                    continue  # missing (erasure reports it) or sealed already
                associated = _keys.file_aad(gallery_id, subject_pk, capture_id, role)
                _stage_file(p, _keys.seal_file_bytes(dek, p.read_bytes(), associated), hooks)
    tighten_sqlite_modes(connection)


def decrypt_gallery(connection, hooks: Hooks) -> None:
    """Undo :func:`encrypt_gallery` (downgrade below 0004): needs the gallery's master key."""
    settings = dict(
        connection.execute(
            sa.select(_setting.c.key, _setting.c.value).where(
                _setting.c.key.in_([_keys.GALLERY_ID_SETTING, _keys.MASTER_KEY_ID_SETTING])
            )
        ).all()
    )
    gallery_id = settings.get(_keys.GALLERY_ID_SETTING)
    if gallery_id is None:
        return
    master, problem = _keys.resolve_master_key(
        gallery_id, settings.get(_keys.MASTER_KEY_ID_SETTING)
    )
    has_subjects = connection.execute(sa.select(sa.func.count()).select_from(_subject)).scalar()
    if master is None and has_subjects:
        raise KeyUnavailableError(f"cannot decrypt the gallery to downgrade it: {problem}")
    for subject_pk, _, sealed_name in list(_subjects(connection)):
        wrapped = connection.execute(
            sa.select(_data_key.c.wrapped).where(_data_key.c.subject_id == subject_pk)
        ).scalar_one()
        dek = _keys.unseal(
            master.key, wrapped, _keys.wrap_aad(gallery_id, "subject", subject_pk), "a data key"
        )
        name = (
            None
            if sealed_name is None
            else _keys.unseal(dek, sealed_name, _keys.name_aad(gallery_id, subject_pk), "a name")
        )
        connection.execute(
            sa.update(_subject)
            .where(_subject.c.id == subject_pk)
            .values(display_name=None if name is None else name.decode())
        )
        captures = connection.execute(
            sa.select(_capture.c.id, _capture.c.sealed).where(_capture.c.subject_id == subject_pk)
        ).all()
        for capture_id, sealed in captures:
            plain = json.loads(
                _keys.unseal(
                    dek, sealed, _keys.capture_aad(gallery_id, subject_pk, capture_id), "a capture"
                )
            )
            connection.execute(
                sa.update(_capture)
                .where(_capture.c.id == capture_id)
                .values(content_hash=plain["content_hash"], source_path=plain["source_path"])
            )
            templates = connection.execute(
                sa.select(
                    _template.c.id,
                    _template.c.kind,
                    _template.c.version,
                    _template.c.shape,
                    _template.c.data,
                ).where(_template.c.capture_id == capture_id)
            ).all()
            for template_id, kind, version, shape, data in templates:
                associated = _keys.template_aad(
                    gallery_id, subject_pk, template_id, kind, version, shape
                )
                connection.execute(
                    sa.update(_template)
                    .where(_template.c.id == template_id)
                    .values(data=_keys.unseal(dek, data, associated, "a template"))
                )
            files = connection.execute(
                sa.select(_capture_file.c.role, _capture_file.c.path).where(
                    _capture_file.c.capture_id == capture_id
                )
            ).all()
            for role, path in files:
                p = Path(path)
                if not p.is_file() or not _keys.is_sealed_file(p):
                    continue
                associated = _keys.file_aad(gallery_id, subject_pk, capture_id, role)
                blob = p.read_bytes()[len(_keys.FILE_MAGIC) :]
                _stage_file(p, _keys.unseal(dek, blob, associated, f"file {p}"), hooks)
    connection.execute(
        sa.delete(_setting).where(
            _setting.c.key.in_([_keys.GALLERY_ID_SETTING, _keys.MASTER_KEY_ID_SETTING])
        )
    )
