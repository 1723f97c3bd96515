"""Settings: JSON values by key, and the decision thresholds and descriptor versions kept there.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`).
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from gallery_db._errors import NotFoundError
from gallery_db._models import Setting
from gallery_db._records import Threshold, check_name, check_score
from gallery_db._store import Store, check_json, now

_NO_DEFAULT = object()
_RESERVED = "encryption:"  # the gallery id and master key id (gallery_db._keys)


class Settings(Store):
    """Store and read settings, thresholds and descriptor versions."""

    def set_setting(self, key: str, value) -> None:
        """Store a JSON-serialisable setting under ``key`` (replacing any previous value)."""
        check_name("key", key, max_len=128)
        if key.startswith(_RESERVED):
            raise ValueError(
                f"key must not start with {_RESERVED!r} (the gallery's encryption settings); "
                f"got {key!r}"
            )
        check_json(f"setting {key!r}", value)

        def work(s: Session) -> None:
            # One upsert: two booths storing a new key at once do not collide on it.
            if s.get_bind().dialect.name == "postgresql":
                from sqlalchemy.dialects.postgresql import insert
            else:
                from sqlalchemy.dialects.sqlite import insert
            stmt = insert(Setting).values(key=key, value=value, updated_at=now())
            s.execute(
                stmt.on_conflict_do_update(
                    index_elements=[Setting.key],
                    set_={"value": stmt.excluded.value, "updated_at": stmt.excluded.updated_at},
                )
            )

        self._write("storing a setting", work)

    def setting(self, key: str, default=_NO_DEFAULT):
        """The setting stored under ``key``; ``default`` (or :class:`NotFoundError`) if none."""
        check_name("key", key, max_len=128)
        with self._read("reading a setting") as s:
            row = s.get(Setting, key)
        if row is None:
            if default is _NO_DEFAULT:
                raise NotFoundError(f"no setting {key!r} in the gallery")
            return default
        return row.value

    def settings(self) -> dict:
        """Every stored setting, by key (not the gallery's own ``encryption:`` ones)."""
        with self._read("listing settings") as s:
            rows = s.scalars(select(Setting).order_by(Setting.key))
            return {r.key: r.value for r in rows if not r.key.startswith(_RESERVED)}

    def set_threshold(
        self,
        kind: str,
        version: str,
        value: float,
        *,
        target_fmr: float | None = None,
        support: dict | None = None,
    ) -> None:
        """Store the decision threshold for scores of templates ``kind``/``version``.

        ``target_fmr`` is the false-match rate the threshold was chosen for on a labelled
        gallery (recorded with it); ``support`` (JSON) what it rests on: the number of
        comparisons, its interval, the score calibration.
        """
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        value = check_score("value", value)
        target_fmr = check_score("target_fmr", target_fmr, optional=True)
        if target_fmr is not None and not 0.0 <= target_fmr <= 1.0:
            raise ValueError(f"target_fmr must be in [0, 1]; got {target_fmr}")
        if support is not None and not isinstance(support, dict):
            raise ValueError(f"support must be a dict; got {type(support).__name__}")
        entry = {"value": value, "target_fmr": target_fmr}
        if support is not None:
            entry["support"] = support
        self.set_setting(f"threshold:{kind}:{version}", entry)

    def threshold(self, kind: str, version: str) -> Threshold:
        """The stored threshold for ``kind``/``version``; :class:`NotFoundError` if none."""
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        key = f"threshold:{kind}:{version}"
        with self._read("reading a threshold") as s:
            row = s.get(Setting, key)
        if row is None:
            raise NotFoundError(
                f"no threshold stored for templates of kind {kind!r} version {version!r}"
            )
        return Threshold(
            kind,
            version,
            float(row.value["value"]),
            row.value.get("target_fmr"),
            row.updated_at,
            row.value.get("support"),
        )

    def set_descriptor_version(self, kind: str, version: str) -> None:
        """Record which version of templates of ``kind`` the booth uses."""
        check_name("kind", kind, max_len=32)
        check_name("version", version)
        self.set_setting(f"descriptor_version:{kind}", version)

    def descriptor_version(self, kind: str) -> str:
        """The version of templates of ``kind`` the booth uses; :class:`NotFoundError` if unset."""
        check_name("kind", kind, max_len=32)
        try:
            return self.setting(f"descriptor_version:{kind}")
        except NotFoundError:
            raise NotFoundError(
                f"no descriptor version set for templates of kind {kind!r}"
            ) from None
