"""What a gallery has and lacks before a booth can decide on walkers (``facebooth doctor``).

:func:`diagnose` reads a gallery (never creates, upgrades or writes it) and returns one
:class:`Check` per concern: the schema, the master key, the rig's calibration, the
recognition models, the threshold and its support, the enrolled subjects and their
templates, and the results waiting in an outbox. A check that is ``MISSING`` stops the
booth from identifying and says the command that supplies it; ``WARN`` does not stop it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

OK = "OK"
MISSING = "MISSING"
WARN = "WARN"

# The keys under which a stored threshold may keep its support (training writes them
# beside ``value`` and ``target_fmr`` when it measured them).


@dataclass(frozen=True)
class Check:
    """One line of the diagnosis.

    Attributes
    ----------
    name : str
        What is checked (``"schema"``, ``"key"``, ``"calibration"``, ...).
    status : str
        ``"OK"``, ``"MISSING"`` (the booth cannot identify) or ``"WARN"``.
    detail : str
        What was found, one line.
    todo : str or None
        The command that supplies what is missing (or answers the warning).
    data : dict
        The figures behind the line, for ``--json``.
    """

    name: str
    status: str
    detail: str
    todo: str | None = None
    data: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "status": self.status,
            "detail": self.detail,
            "todo": self.todo,
            **self.data,
        }


@dataclass(frozen=True)
class Diagnosis:
    """Every check of one gallery, in order; ``can_identify`` when none is missing."""

    url: str
    rig: str
    checks: tuple[Check, ...]

    @property
    def can_identify(self) -> bool:
        return all(c.status != MISSING for c in self.checks)

    def to_dict(self) -> dict:
        return {
            "url": self.url,
            "rig": self.rig,
            "can_identify": self.can_identify,
            "checks": [c.to_dict() for c in self.checks],
        }


def diagnose(db_url=None, *, rig: str, outbox=None) -> Diagnosis:
    """Check what the gallery at ``db_url`` has and lacks for booth ``rig``.

    Parameters
    ----------
    db_url : str, optional
        The gallery (see :func:`facebooth.booth.open_gallery`); it is only read.
    rig : str
        The rig whose active calibration the booth needs.
    outbox : path-like, optional
        A folder of results kept by ``identify``/``verify`` (see
        :mod:`facebooth.booth._outbox`), counted when given.
    """
    from gallery_db import (
        Gallery,
        SchemaVersionError,
        current_revision,
        describe_url,
        head_revision,
        make_engine,
        resolve_url,
    )

    url = resolve_url(db_url)
    where = describe_url(url)
    db = f"--db {where}"
    checks = []
    try:
        engine = make_engine(url, must_exist=True)
    except SchemaVersionError:  # no SQLite file: the first ``calibrate --store`` creates it
        checks.append(
            Check(
                "schema",
                MISSING,
                f"no gallery at {where}",
                f"facebooth calibrate SPHERE_FRAMESET --rig {rig} --store {db}",
                {"revision": None, "head": head_revision()},
            )
        )
        return Diagnosis(where, rig, tuple(checks + _outbox_checks(outbox, db)))
    try:
        current = current_revision(engine)
    finally:
        engine.dispose()
    head = head_revision()
    revision = {"revision": current, "head": head}
    if current != head:
        found = "no facebooth schema" if current is None else f"schema revision {current}"
        checks.append(
            Check(
                "schema",
                MISSING,
                f"{found}; this facebooth needs {head}",
                f"facebooth db upgrade {db}",
                revision,
            )
        )
        return Diagnosis(where, rig, tuple(checks + _outbox_checks(outbox, db)))
    checks.append(Check("schema", OK, f"revision {current} (this facebooth's)", None, revision))
    with Gallery(url) as gallery:
        checks.append(_key_check(gallery, db))
        checks.append(_calibration_check(gallery, rig, db))
        checks += _other_calibrations(gallery, rig)
        models = model_report(gallery)
        checks += _model_checks(models, db)
        checks.append(_threshold_check(gallery, models, db))
        checks += _subject_checks(gallery, models, db)
    return Diagnosis(where, rig, tuple(checks + _outbox_checks(outbox, db)))


def _when(moment) -> str:
    return f"{moment:%Y-%m-%d %H:%M}"


def _key_check(gallery, db: str) -> Check:
    status = gallery.encryption_status()
    data = {
        "master_key_id": status.master_key_id,
        "key_source": status.key_source,
        "key_file": status.key_file,
    }
    if status.key_problem is None:
        return Check(
            "key", OK, f"master key {status.master_key_id} from {status.key_source}", None, data
        )
    return Check(
        "key",
        MISSING,
        f"master key {status.master_key_id}: {status.key_problem}",
        f"restore the key file {status.key_file} or set FACEBOOTH_MASTER_KEY "
        f"(facebooth encryption status {db})",
        data,
    )


def _calibration_figures(stored) -> dict:
    residuals = stored.arrays.get("residuals")
    sphere = dict(stored.meta.get("sphere") or {})
    return {
        "calibration_id": stored.id,
        "created_at": stored.created_at.isoformat(),
        "degree": stored.degree,
        "fit_residuals": None if residuals is None else [float(r) for r in residuals],
        "sphere_radius_px": sphere.get("radius"),
        "fit_pixels": sphere.get("n_pixels"),
    }


def _calibration_check(gallery, rig: str, db: str) -> Check:
    from gallery_db import NotFoundError

    try:
        stored = gallery.active_calibration(rig)
    except NotFoundError:
        return Check(
            "calibration",
            MISSING,
            f"rig {rig!r} has no active calibration",
            f"facebooth calibrate SPHERE_FRAMESET --rig {rig} --store {db}",
            {"rig": rig},
        )
    figures = _calibration_figures(stored)
    text = f"rig {rig!r}: calibration {stored.id} of {_when(stored.created_at)}"
    if figures["fit_residuals"]:
        text += ", fit residuals " + " ".join(f"{r:.4f}" for r in figures["fit_residuals"])
    if figures["sphere_radius_px"] is not None:
        text += f", sphere r={figures['sphere_radius_px']:.1f} px"
    return Check("calibration", OK, text, None, {"rig": rig, **figures})


def _other_calibrations(gallery, rig: str) -> list[Check]:
    """The active calibrations of the gallery's other rigs (information only)."""
    return [
        Check(
            "calibration",
            OK,
            f"rig {c.rig!r}: calibration {c.id} of {_when(c.created_at)} (another rig)",
            None,
            {"rig": c.rig, "calibration_id": c.id, "created_at": c.created_at.isoformat()},
        )
        for c in gallery.calibrations()
        if c.active and c.rig != rig
    ]


def model_report(gallery) -> dict:
    """The recognition models a booth on ``gallery`` would use, and where they come from.

    Returns
    -------
    dict
        ``source`` (``"gallery"``; ``"shipped"`` when the gallery has none of its own
        and the booth identifies with the model shipped with facebooth; None when that
        is missing too), ``template_version`` (what templates and the threshold are
        keyed by) and, for ``"descriptor"`` and ``"matcher"``, None or a dict with
        ``id``, ``name``, ``version``, ``created_at`` and ``people`` (how many people it
        was fitted on, when stored). A shipped model adds ``shipped`` (its header's
        threshold, target FMR and support).
    """
    active = {m.kind: m for m in gallery.models() if m.active}
    if not active:
        return _shipped_report()

    def describe(info):
        if info is None:
            return None
        shape = info.array_shapes.get("classes")
        return {
            "id": info.id,
            "name": info.name,
            "version": info.version,
            "created_at": info.created_at.isoformat(),
            "people": int(shape[0]) if shape else None,
        }

    descriptor, matcher = active.get("descriptor"), active.get("matcher")
    version = None
    if descriptor is not None:  # as facebooth.booth._services.BoothModels.template_version
        version = f"{descriptor.version.replace('/', ':')}+m{descriptor.id}"
    return {
        "source": "gallery" if descriptor is not None or matcher is not None else None,
        "template_version": version,
        "descriptor": describe(descriptor),
        "matcher": describe(matcher),
    }


def _shipped_report() -> dict:
    from facebooth.booth._shipped import load_shipped_models, shipped_model_header

    try:
        models = load_shipped_models()
        header = shipped_model_header()
    except ValueError:
        return {"source": None, "template_version": None, "descriptor": None, "matcher": None}
    made = header["provenance"].get("synthetic_booth", {})

    def describe(name, version):
        return {
            "id": None,
            "name": name,
            "version": version,
            "created_at": None,
            "people": made.get("people"),
        }

    support = {k: v for k, v in header["support"].items() if k != "calibration"}
    return {
        "source": "shipped",
        "template_version": models.template_version,
        "descriptor": describe("normal-map", header["descriptor"]["version"]),
        "matcher": describe(header["matcher"]["name"], header["matcher"]["kind"]),
        "shipped": {
            "name": header["name"],
            "threshold": header["threshold"],
            "target_fmr": header["target_fmr"],
            "support": support,
        },
    }


def _model_checks(models: dict, db: str) -> list[Check]:
    if models["source"] == "shipped":
        info = models["descriptor"]
        text = (
            f"none of the gallery's own: the shipped model {models['shipped']['name']} "
            f"(trained on {info['people']} synthetic people); facebooth train adapts it to "
            "your own population"
        )
        return [
            Check("descriptor", OK, text, None, {"descriptor": info}),
            Check(
                "matcher",
                OK,
                f"{models['matcher']['name']} of the shipped model",
                None,
                {"matcher": models["matcher"]},
            ),
        ]
    checks = []
    for kind in ("descriptor", "matcher"):
        info = models[kind]
        if info is None:
            checks.append(
                Check(
                    kind,
                    MISSING,
                    f"no active {kind} model",
                    f"facebooth train --manifest FILE {db}",
                    {kind: None},
                )
            )
            continue
        text = f"{info['name']} model {info['id']} of {info['created_at'][:16].replace('T', ' ')}"
        text += f" from the {models['source']}"
        if info["people"] is not None:
            text += f", fitted on {info['people']} people"
        checks.append(Check(kind, OK, text, None, {kind: info}))
    return checks


def _threshold_check(gallery, models: dict, db: str) -> Check:
    from facebooth.booth._services import TEMPLATE_KIND
    from gallery_db import NotFoundError

    version = models["template_version"]
    if models["source"] == "shipped":
        shipped = models["shipped"]
        return _support_check(
            shipped["threshold"], shipped["target_fmr"], shipped["support"], db, "shipped"
        )
    if version is None:
        return Check(
            "threshold",
            MISSING,
            "no threshold (no descriptor)",
            f"facebooth train --manifest FILE {db}",
        )
    try:
        stored = gallery.setting(f"threshold:{TEMPLATE_KIND}:{version}")
    except NotFoundError:
        return Check(
            "threshold",
            MISSING,
            f"no threshold for templates {version}",
            f"facebooth train --manifest FILE {db}",
        )
    return _support_check(
        stored.get("value"), stored.get("target_fmr"), stored.get("support"), db, "gallery"
    )


def _support_check(value, fmr, support, db: str, source: str) -> Check:
    support = support or {}
    nonmated, interval = support.get("n_nonmated"), support.get("interval")
    data = {
        "threshold": value,
        "target_fmr": fmr,
        "n_nonmated": nonmated,
        "interval": interval,
        "source": source,
    }
    text = f"{value:.4f}" + (f" at FMR {fmr:g}" if fmr is not None else "")
    if source == "shipped":
        text += " (the shipped model's)"
    if nonmated is None or interval is None:
        return Check(
            "threshold",
            WARN,
            text + "; its support (non-mated comparisons, interval) is not stored: retrain",
            f"facebooth train --manifest FILE {db}",
            data,
        )
    lo, hi = interval
    text += f" from {nonmated} non-mated comparisons, interval [{lo:.4f}, {hi:.4f}]"
    return Check("threshold", OK, text, None, data)


def _subject_checks(gallery, models: dict, db: str) -> list[Check]:
    from facebooth.booth._services import TEMPLATE_KIND

    subjects = gallery.count_subjects()
    kinds = [k for k in gallery.template_kinds() if k[0] == TEMPLATE_KIND]
    current = models["template_version"]
    stale = {version: n for kind, version, _, n in kinds if version != current}
    fresh = sum(n for kind, version, _, n in kinds if version == current)
    data = {"subjects": subjects, "templates": fresh, "stale_templates": sum(stale.values())}
    checks = [
        Check(
            "subjects",
            OK if subjects else WARN,
            f"{subjects} enrolled, {fresh} templates of the active descriptor",
            None if subjects else f"facebooth enroll --subject ID FRAMESET {db}",
            data,
        )
    ]
    if stale:
        versions = ", ".join(f"{n} of {v}" for v, n in sorted(stale.items()))
        checks.append(
            Check(
                "templates",
                WARN,
                f"templates of an earlier descriptor ({versions}) are not searched: enrol their subjects again",
                f"facebooth enroll --subject ID --add FRAMESET {db}",
                {"stale": stale},
            )
        )
    return checks


def _outbox_checks(outbox, db: str) -> list[Check]:
    if outbox is None:
        return []
    from facebooth.booth._outbox import read_outbox

    kept, unreadable = read_outbox(outbox)
    data = {"outbox": str(outbox), "kept": len(kept), "unreadable": len(unreadable)}
    if not kept and not unreadable:
        return [Check("outbox", OK, f"nothing kept in {outbox}", None, data)]
    text = f"{len(kept)} results kept in {outbox}, not yet in the gallery"
    if unreadable:
        text += f"; {len(unreadable)} unreadable files"
    return [Check("outbox", WARN, text, f"facebooth outbox replay --outbox {outbox} {db}", data)]
