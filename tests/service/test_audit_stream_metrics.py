"""The audit log (a biometric read writes a row, a plain read does not), the live event
stream, and /metrics in the Prometheus text format."""

from __future__ import annotations

import threading

from prometheus_client.parser import text_string_to_metric_families

from tests.service.conftest import headers, multipart


def _audit(client, keys, **params):
    r = client.get("/v1/audit", params=params, headers=headers(keys, "auditor"))
    assert r.status_code == 200, r.text
    return r.json()["entries"]


def _operator_key_id(client, keys):
    return keys["operator"].split("_")[1]


def test_a_biometric_read_is_audited_and_a_plain_read_is_not(client, keys, trained):
    _, walkers = trained
    op = headers(keys, "operator")
    r = client.post(
        "/v1/captures",
        params={"subject": "audited", "mode": "enrol"},
        files=multipart(walkers["s0002", "0"]),
        headers=op,
    )
    assert r.status_code == 200, r.text
    capture = r.json()["captures"][0]["id"]
    try:
        before = _audit(client, keys, subject="audited")
        assert client.get("/v1/subjects/audited", headers=op).status_code == 200
        assert client.get("/v1/subjects", headers=op).status_code == 200
        assert _audit(client, keys, subject="audited") == before  # no biometric data read
        r = client.get(f"/v1/subjects/audited/captures/{capture}/mesh.ply", headers=op)
        assert r.status_code == 200
        rows = _audit(client, keys, subject="audited")
        assert len(rows) == len(before) + 1
        row = rows[0]
        assert (row["what"], row["capture_id"], row["key_id"]) == (
            "mesh.ply",
            capture,
            _operator_key_id(client, keys),
        )
    finally:
        assert client.delete("/v1/subjects/audited", headers=op).status_code == 200
    # the erasure is audited too, and the record outlives the subject
    assert [r["what"] for r in _audit(client, keys, subject="audited")][:2] == [
        "erase",
        "mesh.ply",
    ]


def test_the_stream_delivers_a_new_event(client, keys, trained):
    db, _ = trained
    from gallery_db import Gallery

    with Gallery(db) as g:
        newest = g.events(limit=1)
        last = newest[0].id if newest else 0
        got = {}

        def listen():
            with client.stream(
                "GET",
                "/v1/events/stream",
                params={"max_events": 1, "timeout_s": 20, "kind": "failed_capture"},
                headers={**headers(keys, "auditor"), "Last-Event-ID": str(last)},
            ) as r:
                got["status"] = r.status_code
                got["text"] = "".join(r.iter_text())

        listener = threading.Thread(target=listen)
        listener.start()
        event_id = g.record_failed_capture("too dark", stage="ambient", booth_id="booth-9")
        listener.join(timeout=30)
    assert not listener.is_alive(), "the stream did not deliver within 20 s"
    assert got["status"] == 200
    frames = [f for f in got["text"].split("\n\n") if f.startswith("id:")]
    assert len(frames) == 1
    assert frames[0].startswith(f"id: {event_id}\nevent: failed_capture\ndata: ")
    assert '"reason": "too dark"' in frames[0]


def _samples(client):
    text = client.get("/metrics").text
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


def test_metrics_parse_and_count_requests_and_failures_to_acquire(client, keys, trained):
    from capture import load_frameset, save_frameset

    _, walkers = trained
    before = _samples(client)
    assert client.get("/v1/subjects", headers=headers(keys, "auditor")).status_code == 403
    # a frame set of another rig is refused by the booth (a failure to acquire)
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        fs = load_frameset(walkers["s0001", "1"])
        save_frameset(fs.replace(rig="other-rig"), Path(tmp) / "w")
        r = client.post(
            "/v1/captures", files=multipart(Path(tmp) / "w"), headers=headers(keys, "booth")
        )
    assert r.status_code == 422 and r.json()["error"]["code"] == "capture_rejected"
    after = _samples(client)
    forbidden = (
        "facebooth_requests_total",
        (("method", "GET"), ("route", "/v1/subjects"), ("status", "403")),
    )
    assert after[forbidden] == before.get(forbidden, 0) + 1
    fta = ("facebooth_failures_to_acquire_total", (("stage", "calibration"),))
    assert after[fta] == before.get(fta, 0) + 1
    assert after["facebooth_queue_depth", ()] == 0
    assert after["facebooth_workers", ()] == 2
    names = {name for name, _ in after}
    assert "facebooth_request_seconds_bucket" in names
