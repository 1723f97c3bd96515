"""The service on each backend (SQLite, and PostgreSQL where FACEBOOTH_TEST_POSTGRES_URL
names a server), on a gallery without a calibration or models; and the process pool
(the default executor) identifying a walker on the trained gallery."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from capture import FrameSet, save_frameset
from facebooth.service import create_app
from gallery_db import Gallery
from tests.gallery_db._backends import _postgres_admin, db_url  # noqa: F401 - fixtures
from tests.service.conftest import multipart


def test_a_gallery_without_models_serves_reads_and_refuses_captures(db_url, tmp_path):  # noqa: F811
    with Gallery(db_url, create=True, data_dir=tmp_path / "files") as g:
        keys = {role: g.create_api_key(role, role).key for role in ("booth", "operator", "auditor")}
        event = g.record_failed_capture("too dark", stage="ambient", booth_id="booth")
        g.record_audit("normals.png", key_id=None, subject_id="someone")
    rng = np.random.default_rng(0)
    fs = FrameSet(
        frames=rng.uniform(0.2, 0.8, (4, 480, 640)).astype(np.float32),
        light_ids=("L1", "L2", "L3", "L4"),
        rig="photoface-default",
        bit_depth=16,
    )
    folder = save_frameset(fs, tmp_path / "walker")
    app = create_app(db_url, workers=1, executor="thread")
    with TestClient(app, raise_server_exceptions=False) as client:
        health = client.get("/healthz").json()
        assert health["booth"].startswith("no active calibration")
        r = client.post(
            "/v1/captures", files=multipart(folder), headers={"X-API-Key": keys["booth"]}
        )
        assert r.status_code == 409 and r.json()["error"]["code"] == "not_ready"
        page = client.get("/v1/subjects", headers={"X-API-Key": keys["operator"]}).json()
        assert page["total"] == 0 and page["subjects"] == []
        events = client.get("/v1/events", headers={"X-API-Key": keys["booth"]}).json()["events"]
        assert [e["id"] for e in events] == [event]
        audit = client.get("/v1/audit", headers={"X-API-Key": keys["auditor"]}).json()
        assert [(a["what"], a["subject_id"]) for a in audit["entries"]] == [
            ("normals.png", "someone")
        ]
        r = client.delete("/v1/subjects/nobody", headers={"X-API-Key": keys["operator"]})
        assert r.status_code == 404


@pytest.mark.slow
def test_the_process_pool_enrols_and_identifies(trained, keys):
    db, walkers = trained
    app = create_app(db, workers=1, executor="process")
    op = {"X-API-Key": keys["operator"]}
    with TestClient(app, raise_server_exceptions=False) as client:
        r = client.post(
            "/v1/captures",
            params={"subject": "proc-1", "mode": "enrol"},
            files=multipart(walkers["s0001", "0"]),
            headers=op,
        )
        assert r.status_code == 200, r.text
        try:
            r = client.post("/v1/captures", files=multipart(walkers["s0001", "1"]), headers=op)
            assert r.status_code == 200, r.text
            assert r.json()["candidates"][0]["subject"] == "proc-1"
            # an error raised in a worker process arrives whole
            r = client.post(
                "/v1/verify",
                params={"subject": "nobody"},
                files=multipart(walkers["s0001", "1"]),
                headers=op,
            )
            assert r.status_code == 404 and r.json()["error"]["code"] == "unknown_subject"
        finally:
            assert client.delete("/v1/subjects/proc-1", headers=op).status_code == 200
