"""Rig calibrations: named arrays, one active calibration per rig.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`); stored and
activated as :mod:`gallery_db._named_arrays` stores trained models.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

from gallery_db._errors import NotFoundError
from gallery_db._models import Calibration, CalibrationArray
from gallery_db._named_arrays import NamedArrays
from gallery_db._records import CalibrationInfo, StoredCalibration, check_name
from gallery_db._store import Store

CALIBRATIONS = NamedArrays(
    Calibration,
    CalibrationArray,
    busy="another calibration of rig {key!r} was activated at the same time; retry",
)


def _calibration_fields(cal: Calibration) -> dict:
    """What :class:`StoredCalibration` and :class:`CalibrationInfo` both say of a calibration."""
    return CALIBRATIONS.row_fields(cal, "degree")


def _stored_calibration(cal: Calibration) -> StoredCalibration:
    return StoredCalibration(
        **_calibration_fields(cal),
        arrays=MappingProxyType(CALIBRATIONS.arrays(cal)),
        meta=MappingProxyType(dict(cal.meta)),
    )


class Calibrations(Store):
    """Store, activate and read rig calibrations."""

    def store_calibration(
        self,
        rig: str,
        degree: int,
        arrays: Mapping[str, np.ndarray],
        **options,
    ) -> int:
        """Store a rig's calibration and (by default) make it the rig's active one.

        One transaction: the calibration and all of its arrays are stored, and the
        previous active calibration of ``rig`` deactivated, or nothing changes.

        Parameters
        ----------
        rig : str
            The rig's name.
        degree : int
            Degree of the shading basis.
        arrays : mapping of str to ndarray
            At least one named array (e.g. ``coefficients`` (n_lights, n_basis),
            ``table_normals`` (N, 3), ``table_signatures`` (N, n_lights)). The same
            dtypes as :meth:`store_model` takes, read back bit for bit with dtype and
            shape; object and structured arrays are refused.
        **options
            ``meta`` (JSON-serialisable: light ids, fit residual figures, ...),
            ``activate`` (default True: the rig's active calibration) and ``created_at``,
            as for every store of named arrays (:meth:`store_model`).

        Returns
        -------
        int
            The calibration's id.

        Raises
        ------
        ValueError
            A bad rig, degree, array or meta (nothing is stored).
        GalleryError
            Another booth activated a calibration of ``rig`` at the same moment and the
            database could not order the two (retry). On PostgreSQL concurrent
            activations of one rig wait for each other instead (an advisory lock).
        """
        check_name("rig", rig)
        if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 0:
            raise ValueError(f"degree must be a non-negative int; got {degree!r}")
        return CALIBRATIONS.store(
            self,
            rig,
            arrays,
            allow_empty=False,
            columns={"degree": int(degree)},
            **options,
        )

    def activate_calibration(self, calibration_id: int) -> None:
        """Make a stored calibration the active one of its rig (the previous one is deactivated)."""
        CALIBRATIONS.activate(self, calibration_id)

    def calibration(self, calibration_id: int) -> StoredCalibration:
        """A stored calibration with its arrays; :class:`NotFoundError` when there is none."""
        with self._read("reading a calibration") as s:
            return _stored_calibration(CALIBRATIONS.get(s, calibration_id))

    def active_calibration(self, rig: str) -> StoredCalibration:
        """The active calibration of ``rig``; :class:`NotFoundError` when it has none."""
        check_name("rig", rig)
        with self._read("reading the active calibration") as s:
            cal = CALIBRATIONS.active(s, rig)
            if cal is None:
                raise NotFoundError(
                    f"rig {rig!r} has no active calibration; run `facebooth calibrate "
                    f"SPHERE_FRAMESET --rig {rig} --store --db {self.describe()}`"
                )
            return _stored_calibration(cal)

    def calibrations(self, rig: str | None = None) -> list[CalibrationInfo]:
        """Stored calibrations (newest first), optionally of one rig, without their arrays."""
        if rig is not None:
            check_name("rig", rig)
        with self._read("listing calibrations") as s:
            return [
                CalibrationInfo(
                    **_calibration_fields(c),
                    array_shapes=MappingProxyType({a[0]: tuple(a[2]) for a in arrays}),
                )
                for c, arrays in CALIBRATIONS.listing(s, rig)
            ]
