"""One JSON error body with the right status; size limits before anything is decoded."""

from __future__ import annotations

import io
import struct
import zlib

import pytest

from tests.service.conftest import headers, multipart, zipped


def _png_claiming(width: int, height: int) -> bytes:
    """A tiny PNG whose header claims ``width`` x ``height`` 16-bit grey pixels."""
    ihdr = struct.pack(">IIBBBBB", width, height, 16, 0, 0, 0, 0)

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64))


def _shape_ok(r, status, field=...):
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message", "field"}
    message = body["error"]["message"]
    assert message and "\n" not in message and "Traceback" not in r.text
    if field is not ...:
        assert body["error"]["field"] == field
    return body["error"]


def test_an_image_claiming_20000x20000_is_413_before_decoding(client, keys, trained, monkeypatch):
    import cv2

    decoded = []
    real = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda *a, **k: decoded.append(1) or real(*a, **k))
    _, walkers = trained
    parts = multipart(walkers["s0001", "1"])
    name = parts[1][1][0]
    parts[1] = ("frames", (name, _png_claiming(20000, 20000)))
    before = client.get("/v1/events", headers=headers(keys, "operator")).json()["events"]
    r = client.post("/v1/captures", files=parts, headers=headers(keys, "booth"))
    error = _shape_ok(r, 413, "frames")
    assert error["code"] == "image_too_large" and "20000x20000" in error["message"]
    assert decoded == []
    after = client.get("/v1/events", headers=headers(keys, "operator")).json()["events"]
    assert after == before  # refused before the booth saw it: no event


def test_a_request_body_over_the_limit_is_413_unread(trained, keys):
    from fastapi.testclient import TestClient

    from facebooth.service import create_app

    db, walkers = trained
    app = create_app(db, workers=1, executor="thread", max_upload_bytes=10_000)
    with TestClient(app, raise_server_exceptions=False) as small:
        r = small.post(
            "/v1/captures",
            files=[("archive", ("w.zip", zipped(walkers["s0001", "1"])))],
            headers=headers(keys, "booth"),
        )
        _shape_ok(r, 413, "body")
        # chunked: no Content-Length, counted while read
        chunks = (b"--b\r\n" + b"x" * 4096 for _ in range(8))
        r = small.post(
            "/v1/captures",
            content=chunks,
            headers={**headers(keys, "booth"), "Content-Type": "multipart/form-data; boundary=b"},
        )
        _shape_ok(r, 413, "body")


@pytest.mark.parametrize(
    "status, request_",
    [
        (400, ("POST", "/v1/captures", {"files": [("archive", ("a.zip", b"not a zip"))]})),
        (400, ("POST", "/v1/captures", {"files": [("frames", ("L1.png", b"x"))]})),
        (401, ("GET", "/v1/subjects", {"headers": {}})),
        (403, ("GET", "/v1/audit", {})),
        (404, ("GET", "/v1/subjects/nobody", {})),
        (404, ("GET", "/v1/no-such-route", {})),
        (422, ("GET", "/v1/subjects", {"params": {"limit": "many"}})),
        (422, ("GET", "/v1/subjects/nobody/captures/1/face.jpg", {})),
        (422, ("GET", "/v1/events", {"params": {"kind": "party"}})),
    ],
)
def test_error_bodies_have_one_shape(client, keys, status, request_):
    method, path, extra = request_
    extra = {"headers": headers(keys, "operator"), **extra}
    _shape_ok(client.request(method, path, **extra), status)


def test_409_for_a_subject_enrolled_twice_and_422_for_an_invalid_frame_set(client, keys, trained):
    _, walkers = trained
    op = headers(keys, "operator")
    first = client.post(
        "/v1/captures",
        params={"subject": "twice", "mode": "enrol"},
        files=multipart(walkers["s0003", "0"]),
        headers=op,
    )
    assert first.status_code == 200, first.text
    try:
        again = client.post(
            "/v1/captures",
            params={"subject": "twice", "mode": "enrol"},
            files=multipart(walkers["s0003", "1"]),
            headers=op,
        )
        assert _shape_ok(again, 409)["code"] == "duplicate_subject"
        same = client.post(
            "/v1/captures",
            params={"subject": "twice", "mode": "add"},
            files=multipart(walkers["s0003", "0"]),  # the same capture again
            headers=op,
        )
        assert _shape_ok(same, 409)["code"] == "duplicate_capture"
    finally:
        assert client.delete("/v1/subjects/twice", headers=op).status_code == 200
    parts = multipart(walkers["s0003", "1"])
    parts[0] = ("frameset", ("frameset.json", b'{"format": "facebooth-frameset", "version": 9}'))
    bad = client.post("/v1/captures", files=parts, headers=headers(keys, "booth"))
    assert "version" in _shape_ok(bad, 422)["message"]


def test_a_zip_leading_outside_its_folder_is_400(client, keys):
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("frameset.json", "{}")
        zf.writestr("../evil.png", b"x")
    r = client.post(
        "/v1/captures",
        files=[("archive", ("a.zip", buf.getvalue()))],
        headers=headers(keys, "booth"),
    )
    _shape_ok(r, 400, "archive")
