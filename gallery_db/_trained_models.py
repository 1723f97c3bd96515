"""Trained recognition models (descriptor projections, matcher transforms): one active per kind.

Part of :class:`gallery_db.Gallery` (see :mod:`gallery_db._repository`); stored and
activated as :mod:`gallery_db._named_arrays` stores calibrations.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

import numpy as np

from gallery_db._errors import GalleryError, NotFoundError
from gallery_db._models import Model, ModelArray
from gallery_db._named_arrays import NamedArrays
from gallery_db._records import ModelInfo, StoredModel, check_name, check_text
from gallery_db._store import Store

MODELS = NamedArrays(
    Model, ModelArray, busy="another {key} model was activated at the same time; retry"
)


def _model_fields(model: Model) -> dict:
    """What :class:`StoredModel` and :class:`ModelInfo` both say of a stored model."""
    fields = MODELS.row_fields(model, "name", "version")
    fields["meta"] = MappingProxyType(dict(model.meta))
    return fields


def _stored_model(model: Model) -> StoredModel:
    return StoredModel(**_model_fields(model), arrays=MappingProxyType(MODELS.arrays(model)))


class Models(Store):
    """Store, activate, delete and read trained recognition models."""

    def store_model(
        self,
        kind: str,
        name: str,
        version: str,
        arrays: Mapping[str, np.ndarray],
        **options,
    ) -> int:
        """Store a trained recognition model and (by default) make it the active one of its kind.

        One transaction: the model and all of its arrays are stored, and the previous
        active model of ``kind`` deactivated, or nothing changes.

        Parameters
        ----------
        kind : str
            What the model does, e.g. ``"descriptor"`` (turns a capture into a template)
            or ``"matcher"`` (compares templates). At most one model per kind is active.
        name : str
            Which model, e.g. ``"normals-pca-lda"`` or ``"within_scatter"``.
        version : str
            The version of the model's definition, e.g. ``NormalMapDescriptor.version``
            (``"facebooth.normal-map-pca-lda/1"``); up to 64 printable characters.
        arrays : mapping of str to ndarray
            Named arrays (may be empty), e.g. ``"normals.components"`` of shape (k, D)
            float64 or ``"classes"`` of shape (n_people,) ``<U..``. Any dtype a dtype
            string describes (bool, int, float, complex, datetime, ``S``, ``U``, ``V``);
            read back bit for bit with dtype and shape. Object and structured arrays are
            refused.
        **options
            ``meta`` (JSON-serialisable metadata: parameters, groups, training figures;
            no NaN), ``activate`` (default True: make it the active model of ``kind``)
            and ``created_at`` (timezone-aware; default now): the options every store of
            named arrays takes, calibrations too.

        Returns
        -------
        int
            The model's id.

        Raises
        ------
        ValueError
            A bad name, array or meta (nothing is stored).
        GalleryError
            Another booth activated a model of ``kind`` at the same moment and the
            database could not order the two (retry). On PostgreSQL concurrent
            activations of one kind wait for each other instead (an advisory lock).
        """
        check_name("kind", kind, max_len=32)
        check_name("name", name)
        check_text("version", version, max_len=64)
        return MODELS.store(
            self,
            kind,
            arrays,
            allow_empty=True,
            columns={"name": name, "version": version},
            **options,
        )

    def activate_model(self, model_id: int) -> None:
        """Make a stored model the active one of its kind (the previous one is deactivated)."""
        MODELS.activate(self, model_id)

    def delete_model(self, model_id: int) -> None:
        """Delete a stored model that is not active, with its arrays.

        Raises
        ------
        NotFoundError
            No such model.
        GalleryError
            It is the active model of its kind (activate another one first).
        """

        def work(s) -> None:
            model = MODELS.get(s, model_id)
            if model.active:
                raise GalleryError(
                    f"model {model_id} is the active {model.kind} model; activate another "
                    f"{model.kind} model before deleting it"
                )
            MODELS.delete(s, model)

        self._write("deleting a model", work)

    def model(self, model_id: int) -> StoredModel:
        """A stored model with its arrays; :class:`NotFoundError` when there is none."""
        with self._read("reading a model") as s:
            return _stored_model(MODELS.get(s, model_id))

    def active_model(self, kind: str) -> StoredModel:
        """The active model of ``kind`` with its arrays.

        Raises
        ------
        NotFoundError
            The gallery has no active model of ``kind`` (the message says what to do).
        """
        check_name("kind", kind, max_len=32)
        with self._read("reading the active model") as s:
            model = MODELS.active(s, kind)
            if model is None:
                stored = MODELS.count(s, kind)
                todo = "run `facebooth train --manifest FILE`"
                if stored:
                    todo = (
                        f"activate one of the {stored} stored (`facebooth gallery models`, "
                        "`facebooth gallery activate-model ID`), or " + todo
                    )
                raise NotFoundError(f"no active {kind} model in the gallery: {todo}")
            return _stored_model(model)

    def models(self, kind: str | None = None) -> list[ModelInfo]:
        """Stored models (newest first), optionally of one kind, without loading their arrays."""
        if kind is not None:
            check_name("kind", kind, max_len=32)
        with self._read("listing models") as s:
            return [
                ModelInfo(
                    **_model_fields(m),
                    array_shapes=MappingProxyType({a[0]: tuple(a[2]) for a in arrays}),
                    array_dtypes=MappingProxyType({a[0]: a[1] for a in arrays}),
                    nbytes=int(sum(a[3] for a in arrays)),
                )
                for m, arrays in MODELS.listing(s, kind)
            ]
