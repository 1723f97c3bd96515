"""Fixtures of the service tests: a calibrated gallery (the shipped model) of synthetic walkers, the
app on it (thread pool, so one booth is loaded once for the module), and keys per role."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import pytest

from capture import load_frameset, load_rig, read_manifest
from facebooth.booth import Booth
from facebooth.booth._calibrate import calibrate_rig
from facebooth.booth._synthesis import write_synthetic_booth

ROLES = ("booth", "operator", "auditor")


def _trained_gallery(root: Path, db: str) -> dict:
    """Calibrate the default rig (the shipped model identifies: no training); the walkers
    by (subject, session). s0005 and s0006 are left for enrolment through the API."""
    data = write_synthetic_booth(root / "data", subjects=7, sessions=2, seed=11, motion=False)
    entries = read_manifest(data["manifest"])
    rig = load_rig("photoface-default")
    calibration, _, _ = calibrate_rig(load_frameset(data["calibration"]), rig, table_size=4000)
    with Booth(db, rig=rig, need_models=False, create=True) as booth:
        booth.store_calibration(calibration)
    return {(e.subject, e.session): Path(e.path) for e in entries}


@pytest.fixture(scope="package")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("service")
    db = f"sqlite:///{root / 'gallery.sqlite'}"
    return db, _trained_gallery(root, db)


@pytest.fixture(scope="package")
def keys(trained):
    """One key per role, plus a revoked operator key: ``{role: key}``."""
    from gallery_db import Gallery

    db, _ = trained
    with Gallery(db) as g:
        out = {role: g.create_api_key(f"{role}-1", role).key for role in ROLES}
        revoked = g.create_api_key("gone", "operator")
        g.revoke_api_key(revoked.info.key_id)
    out["revoked"] = revoked.key
    return out


@pytest.fixture(scope="package")
def client(trained, keys):
    from fastapi.testclient import TestClient

    from facebooth.service import create_app

    db, _ = trained
    app = create_app(db, workers=2, executor="thread")
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


def headers(keys, role) -> dict:
    return {"X-API-Key": keys[role]}


def zipped(folder: Path, *, inside: str | None = None) -> bytes:
    """A frame-set folder as a zip (at its top, or in the folder ``inside``)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for path in sorted(Path(folder).iterdir()):
            name = path.name if inside is None else f"{inside}/{path.name}"
            zf.write(path, name)
    return buf.getvalue()


def multipart(folder: Path) -> list:
    """A frame-set folder as multipart parts: ``frameset`` and one ``frames`` per image."""
    folder = Path(folder)
    parts = [("frameset", ("frameset.json", (folder / "frameset.json").read_bytes()))]
    for path in sorted(folder.iterdir()):
        if path.name != "frameset.json":
            parts.append(("frames", (path.name, path.read_bytes())))
    return parts
