"""Named arrays with one active per key: what calibrations and trained models both are.

A calibration (one active per rig) and a trained model (one active per kind) are each a
row with JSON metadata and a set of named arrays stored bit for bit. :class:`NamedArrays`
is that concept written once, for both:

- one rule for the arrays, :func:`gallery_db._records.array_bytes`: any plain dtype
  (bool, int, float, complex, datetime, ``S``, ``U``, ``V``), no object or structured
  arrays. It is the wider of the two rules the copies had, the one every caller meets:
  a trained descriptor stores its class labels as ``<U..`` strings;
- one transaction for storing and for activating: the writer's lock from the start on
  SQLite, and on PostgreSQL an advisory lock per key, so that two booths activating a
  row of the same rig or kind wait for each other instead of failing on the unique index;
- the same reads (by id, the active one of a key, a listing without the arrays' bytes).
"""

from __future__ import annotations

import datetime as dt
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import sqlalchemy as sa
from sqlalchemy import delete, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from gallery_db._errors import GalleryError, NotFoundError
from gallery_db._records import array_bytes, check_name, check_time, stored_array
from gallery_db._store import Store, check_json, now


@dataclass(frozen=True)
class NamedArrays:
    """Rows of ``owner`` with named arrays in ``array``, at most one active per key.

    Parameters
    ----------
    owner : type
        The mapped class of the rows (:class:`Calibration`, :class:`Model`): an
        ``_ActiveOwner`` of :mod:`gallery_db._models`, whose ``_active_key`` names the
        column of which each value has at most one active row (``rig``, ``kind``). Its
        table's name is what a row is called in messages and in the PostgreSQL lock.
    array : type
        The mapped class of its arrays, a ``_NamedArray`` with the column ``<owner>_id``.
    busy : str
        The message when another booth activated a row of the same key at the same
        moment; ``{key}`` is replaced by the key's value.
    """

    owner: type
    array: type
    busy: str

    @property
    def key(self) -> str:
        return self.owner._active_key

    @property
    def noun(self) -> str:
        return self.owner.__tablename__

    def _array_rows(self, arrays, *, allow_empty: bool) -> list:
        """Check ``arrays`` (a mapping of name to ndarray) and return their rows, unsaved."""
        if not isinstance(arrays, Mapping):
            raise ValueError(
                f"arrays must be a mapping of name to ndarray; got {type(arrays).__name__}"
            )
        if not arrays and not allow_empty:
            raise ValueError("arrays must be a non-empty mapping of name to ndarray")
        rows = []
        max_len = self.array.name.type.length
        for name, value in arrays.items():
            check_name("arrays name", name, max_len=max_len)
            dtype, shape, data = array_bytes(f"arrays[{name!r}]", value)
            rows.append(self.array(name=name, dtype=dtype, shape=shape, data=data))
        return rows

    def row_fields(self, row, *columns: str) -> dict:
        """The fields every record of a stored row says: its id, key, ``columns``, time, state."""
        fields = {"id": row.id, self.key: getattr(row, self.key)}
        fields.update({name: getattr(row, name) for name in columns})
        fields.update(created_at=row.created_at, active=bool(row.active))
        return fields

    def store(
        self,
        store: Store,
        key_value: str,
        arrays,
        *,
        allow_empty: bool,
        columns: Mapping,
        meta: Mapping | None = None,
        activate: bool = True,
        created_at: dt.datetime | None = None,
    ) -> int:
        """Check and store a row with its arrays in one transaction of ``store``; return its id.

        The public stores (:meth:`Gallery.store_calibration`, :meth:`Gallery.store_model`)
        pass their keyword options here unchanged, so they are defined once:

        meta : mapping, optional
            JSON-serialisable metadata; no NaN.
        activate : bool
            Make the row the active one of ``key_value`` (the previous one is
            deactivated).
        created_at : datetime, optional
            Timezone-aware time it was made; default: now.

        ``columns`` are the row's other columns (checked by the caller). Nothing is
        stored when a check fails.
        """
        rows = self._array_rows(arrays, allow_empty=allow_empty)
        if isinstance(activate, np.bool_):
            activate = bool(activate)
        if not isinstance(activate, bool):
            raise ValueError(f"activate must be a bool; got {activate!r}")
        if meta is not None and not isinstance(meta, Mapping):
            raise ValueError(f"meta must be a mapping; got {type(meta).__name__}")
        meta = dict(check_json("meta", dict(meta or {})))
        created_at = check_time("created_at", created_at) or now()

        def work(s: Session) -> int:
            row_arrays = [
                self.array(name=r.name, dtype=r.dtype, shape=r.shape, data=r.data) for r in rows
            ]  # fresh rows each try: a rolled-back try leaves its objects in its session
            if activate:
                self._deactivate(s, key_value)
            row = self.owner(
                **{self.key: key_value},
                active=activate,
                meta=meta,
                created_at=created_at,
                **dict(columns),
            )
            row.arrays = row_arrays
            s.add(row)
            try:
                s.flush()
            except IntegrityError as exc:
                raise GalleryError(self.busy.format(key=key_value)) from exc
            return row.id

        return store._write(f"storing a {self.noun}", work)

    def activate(self, store: Store, row_id: int) -> None:
        """Make the stored row ``row_id`` the active one of its key, in one transaction."""

        def work(s: Session) -> None:
            row = self.get(s, row_id)
            key_value = getattr(row, self.key)
            self._deactivate(s, key_value, but=row.id)
            try:
                s.execute(update(self.owner).where(self.owner.id == row.id).values(active=True))
            except IntegrityError as exc:
                raise GalleryError(self.busy.format(key=key_value)) from exc

        store._write(f"activating a {self.noun}", work)

    def _deactivate(self, s: Session, key_value: str, *, but: int | None = None) -> None:
        """Lock ``key_value`` for the transaction and deactivate its active row (except ``but``)."""
        self._lock(s, key_value)
        query = update(self.owner).where(
            getattr(self.owner, self.key) == key_value, self.owner.active.is_(True)
        )
        if but is not None:
            query = query.where(self.owner.id != but)
        s.execute(query.values(active=False))

    def delete(self, s: Session, row: object) -> None:
        """Delete ``row`` and its arrays in ``s``'s transaction."""
        s.execute(delete(self.array).where(self._owner_id == row.id))
        s.execute(delete(self.owner).where(self.owner.id == row.id))

    def get(self, s: Session, row_id: int):
        """The stored row ``row_id``; :class:`NotFoundError` when there is none."""
        row = s.get(self.owner, row_id)
        if row is None:
            raise NotFoundError(f"no {self.noun} {row_id} in the gallery")
        return row

    def active(self, s: Session, key_value: str):
        """The active row of ``key_value``, or None."""
        return s.scalars(
            select(self.owner).where(
                getattr(self.owner, self.key) == key_value, self.owner.active.is_(True)
            )
        ).one_or_none()

    def count(self, s: Session, key_value: str) -> int:
        """How many rows of ``key_value`` are stored."""
        key_column = getattr(self.owner, self.key)
        return int(s.scalar(select(func.count(self.owner.id)).where(key_column == key_value)))

    @staticmethod
    def arrays(row) -> dict[str, np.ndarray]:
        """The row's arrays by name, in storage order: fresh arrays, bit for bit."""
        return {
            a.name: stored_array(a.dtype, a.shape, a.data)
            for a in sorted(row.arrays, key=lambda a: a.id)
        }

    def listing(self, s: Session, key_value: str | None) -> list[tuple[object, list[tuple]]]:
        """Rows newest first (of ``key_value``, or all), each with ``(name, dtype, shape, nbytes)``
        of its arrays in storage order, without reading the arrays' bytes."""
        query = select(self.owner).order_by(self.owner.created_at.desc(), self.owner.id.desc())
        if key_value is not None:
            query = query.where(getattr(self.owner, self.key) == key_value)
        rows = list(s.scalars(query))
        arrays: dict[int, list] = {r.id: [] for r in rows}
        if rows:
            a = self.array
            for owner_id, *summary in s.execute(
                select(self._owner_id, a.name, a.dtype, a.shape, func.length(a.data))
                .where(self._owner_id.in_(list(arrays)))
                .order_by(a.id)
            ):
                arrays[owner_id].append(tuple(summary))
        return [(r, arrays[r.id]) for r in rows]

    @property
    def _owner_id(self):
        return getattr(self.array, f"{self.noun}_id")

    def _lock(self, s: Session, key_value: str) -> None:
        """Serialise activations of ``key_value`` by several booths until the transaction ends.

        On PostgreSQL a transaction-level advisory lock keyed by the noun and the key's
        value: a second booth activating a row of the same key waits instead of failing
        on the unique index. SQLite needs none: its writers are serialised by the
        database lock (taken at the transaction's start by :meth:`Store._write`).
        """
        if s.get_bind().dialect.name != "postgresql":
            return
        digest = hashlib.sha256(f"facebooth.{self.noun}.active:{key_value}".encode()).digest()
        key = int.from_bytes(digest[:8], "big", signed=True)
        s.execute(sa.text("SELECT pg_advisory_xact_lock(:key)"), {"key": key})
