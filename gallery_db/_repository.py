"""The gallery repository: every read and write of the store, in plain values.

:class:`Gallery` takes and returns ids, numpy arrays and the frozen dataclasses of
:mod:`gallery_db._records`. Each public method is one transaction: it either does all
of its work or none of it.

It is composed of one class per concept, each in its own module and each a
:class:`gallery_db._store.Store` (the open database): :class:`~gallery_db._subjects.Subjects`
(enrolment, captures, templates, erasure), :class:`~gallery_db._calibrations.Calibrations`
and :class:`~gallery_db._trained_models.Models` (both named arrays with one active per
key, :mod:`gallery_db._named_arrays`), :class:`~gallery_db._events.Events` and
:class:`~gallery_db._settings.Settings` and :class:`~gallery_db._encryption.Encryption`
(what is sealed, key rotation), :class:`~gallery_db._api_keys.ApiKeys` and
:class:`~gallery_db._audit.Audit` (the service's keys and audit log). Inheritance rather than delegation: every
public method keeps its name, signature and docstring on :class:`Gallery` without a
forwarding copy of each, and the parts share one engine and one session factory.
"""

from __future__ import annotations

from types import MappingProxyType

from sqlalchemy import func, select

from gallery_db._api_keys import ApiKeys
from gallery_db._audit import Audit
from gallery_db._calibrations import Calibrations
from gallery_db._encryption import Encryption
from gallery_db._events import Events
from gallery_db._models import Calibration, Capture, Event, Model, Subject
from gallery_db._records import GalleryStats
from gallery_db._settings import Settings
from gallery_db._subjects import Subjects
from gallery_db._trained_models import Models


class Gallery(Subjects, Calibrations, Models, Events, Settings, Encryption, ApiKeys, Audit):
    """The gallery store: subjects, captures, templates, calibrations, models, events, settings.

    Parameters
    ----------
    url : str or sqlalchemy.engine.URL, optional
        The database: a SQLite file path or ``sqlite:///PATH`` (default ``FACEBOOTH_DB``,
        else ``./facebooth.sqlite``) or ``postgresql+psycopg://user@host:port/db``.
    create : bool
        Give an empty database (or a SQLite file that does not exist yet) the current
        schema.
    migrate : bool
        Upgrade a SQLite gallery at an older schema revision to the code's, under its
        write lock, with a :class:`SchemaUpgradedWarning` (see
        :func:`gallery_db.open_schema`). Without it, or for a PostgreSQL gallery or a
        read-only file, an older schema raises :class:`SchemaVersionError` telling to run
        ``facebooth db upgrade``.
    data_dir : str or Path, optional
        Folder for files the gallery keeps (reconstructions, images). Default
        ``FACEBOOTH_GALLERY_DIR``, else, for a SQLite file ``X.sqlite``, the folder
        ``X_files`` beside it; for PostgreSQL there is no default.
    busy_timeout : float
        Seconds a write may wait for other booths in all (default 30): on SQLite for the
        database's write lock, on PostgreSQL for row and advisory locks (``lock_timeout``);
        a write that lost a race (busy, deadlock, serialization failure, connection lost
        before its commit) is run again within this time.
    write_tries : int
        At most this many tries of one write (default 5).

    Raises
    ------
    SchemaVersionError
        The database has no facebooth schema (and ``create`` is false) or is at another
        revision than this code's.
    GalleryUnavailableError
        The database cannot be reached or is not a database (one line, password hidden).

    Notes
    -----
    Every method is one transaction; a write that still fails after its tries raises
    :class:`GalleryBusyError` (other booths held the database) or
    :class:`GalleryUnavailableError`, one line naming the gallery and the operation,
    without SQL or parameters (the driver's exception is the ``__cause__``). Enrolment stores a subject with all of its captures
    and templates or nothing; erasure removes a subject's captures, templates, stored
    files and every candidate entry naming it, and unlinks the events that claimed it.
    """

    def stats(self) -> GalleryStats:
        """Counts of subjects, captures, templates (by kind/version), calibrations, models, events."""
        with self._read("reading the gallery's counts") as s:
            subjects = s.scalar(select(func.count(Subject.id)))
            captures = s.scalar(select(func.count(Capture.id)))
            calibrations = s.scalar(select(func.count(Calibration.id)))
            active = dict(
                s.execute(
                    select(Calibration.rig, Calibration.id)
                    .where(Calibration.active.is_(True))
                    .order_by(Calibration.rig)
                ).all()
            )
            models = s.scalar(select(func.count(Model.id)))
            active_models = dict(
                s.execute(
                    select(Model.kind, Model.id).where(Model.active.is_(True)).order_by(Model.kind)
                ).all()
            )
            events = dict(
                s.execute(
                    select(Event.kind, func.count(Event.id))
                    .group_by(Event.kind)
                    .order_by(Event.kind)
                ).all()
            )
        templates = {
            f"{k}:{v}": {"shape": list(shape), "count": n}
            for k, v, shape, n in self.template_kinds()
        }
        return GalleryStats(
            backend=self.backend,
            url=self.describe(),
            schema_revision=self.schema_revision,
            subjects=int(subjects),
            captures=int(captures),
            templates=MappingProxyType(templates),
            calibrations=int(calibrations),
            active_calibrations=MappingProxyType(active),
            events=MappingProxyType({k: int(n) for k, n in events.items()}),
            models=int(models),
            active_models=MappingProxyType(active_models),
            data_dir=None if self.data_dir is None else str(self.data_dir),
        )
