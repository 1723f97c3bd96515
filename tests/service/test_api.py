"""The service end to end on a trained synthetic gallery: enrol through the API (zip and
multipart), identify and verify walkers, browse and search subjects, render a capture,
read events, erase a subject."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from tests.service.conftest import headers, multipart, zipped


@pytest.fixture(scope="module")
def enrolled(client, keys, trained):
    """s0005 enrolled from a zip (POST /v1/subjects), s0006 from multipart parts
    (POST /v1/captures?mode=enrol)."""
    _, walkers = trained
    r = client.post(
        "/v1/subjects",
        data={"subject": "s0005", "name": "Five"},
        files=[("archives", ("s5.zip", zipped(walkers["s0005", "0"], inside="walker")))],
        headers=headers(keys, "operator"),
    )
    assert r.status_code == 201, r.text
    five = r.json()
    r = client.post(
        "/v1/captures",
        params={"subject": "s0006", "mode": "enrol"},
        files=multipart(walkers["s0006", "0"]),
        headers=headers(keys, "operator"),
    )
    assert r.status_code == 200, r.text
    return five, r.json()


def test_enrolment_reports_captures_and_templates(enrolled):
    five, six = enrolled
    for result, subject in ((five, "s0005"), (six, "s0006")):
        assert result["subject"] == subject
        assert len(result["captures"]) == 1 and result["templates"] == 2  # descriptor + cone
        capture = result["captures"][0]
        assert capture["timings_s"]["total"] > 0
        assert 0 < capture["quality"]["mask_fraction"] <= 1


def test_a_walker_is_identified_with_candidates_threshold_and_stage_times(
    client, keys, trained, enrolled
):
    _, walkers = trained
    r = client.post(
        "/v1/captures",
        files=[("archive", ("w.zip", zipped(walkers["s0005", "1"])))],
        params={"top": 2},
        headers=headers(keys, "booth"),
    )
    assert r.status_code == 200, r.text
    out = r.json()
    assert [c["subject"] for c in out["candidates"]] == ["s0005", "s0006"]
    assert [c["rank"] for c in out["candidates"]] == [1, 2]
    best = out["candidates"][0]["score"]
    assert out["decision"] == ("known" if best >= out["threshold"] else "unknown")
    assert 0 < out["estimated_fmr"] < 1
    stages = {"register", "ambient", "crop", "normals", "mask", "integrate", "total", "search"}
    assert stages <= set(out["timings_s"])
    # the event is the booth's, with the same candidates
    events = client.get(
        "/v1/events", params={"kind": "identify"}, headers=headers(keys, "booth")
    ).json()["events"]
    mine = next(e for e in events if e["id"] == out["event_id"])
    assert mine["booth_id"] == "booth-1"
    assert [c["subject"] for c in mine["candidates"]] == ["s0005", "s0006"]


def test_verify_scores_the_claimed_subject_higher_for_its_own_walker(
    client, keys, trained, enrolled
):
    _, walkers = trained
    own = client.post(
        "/v1/verify",
        params={"subject": "s0006"},
        files=multipart(walkers["s0006", "1"]),
        headers=headers(keys, "booth"),
    )
    other = client.post(
        "/v1/verify",
        params={"subject": "s0006"},
        files=multipart(walkers["s0005", "1"]),
        headers=headers(keys, "booth"),
    )
    assert own.status_code == other.status_code == 200, (own.text, other.text)
    assert own.json()["score"] > other.json()["score"]
    for out in (own.json(), other.json()):
        assert out["decision"] == ("accept" if out["score"] >= out["threshold"] else "reject")


def test_subjects_page_and_search(client, keys, enrolled):
    op = headers(keys, "operator")
    page = client.get("/v1/subjects", params={"limit": 1, "offset": 1}, headers=op).json()
    assert page["total"] == 2 and [s["subject_id"] for s in page["subjects"]] == ["s0006"]
    found = client.get("/v1/subjects", params={"q": "five"}, headers=op).json()
    assert [s["subject_id"] for s in found["subjects"]] == ["s0005"]  # by its name
    assert found["total"] == 1
    detail = client.get("/v1/subjects/s0005", headers=op).json()
    assert detail["subject"]["name"] == "Five"
    assert detail["captures"][0]["renderings"] == [
        "normals.png", "albedo.png", "height.png", "mesh.ply",
    ]  # fmt: skip


def test_renderings_decode_to_the_stored_reconstruction(client, keys, enrolled):
    five, _ = enrolled
    capture = five["captures"][0]["id"]
    op = headers(keys, "operator")
    base = f"/v1/subjects/s0005/captures/{capture}"
    normals = client.get(f"{base}/normals.png", headers=op)
    assert normals.status_code == 200 and normals.headers["content-type"] == "image/png"
    image = cv2.imdecode(np.frombuffer(normals.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.ndim == 3 and image.shape[2] == 3
    # a face: most valid pixels point toward the camera (blue channel = z high)
    lit = image.sum(axis=2) > 0
    assert lit.mean() > 0.1 and np.median(image[..., 0][lit]) > 128  # BGR: B is z
    height = cv2.imdecode(
        np.frombuffer(client.get(f"{base}/height.png", headers=op).content, np.uint8),
        cv2.IMREAD_UNCHANGED,
    )
    assert height.shape == image.shape
    mesh = client.get(f"{base}/mesh.ply", headers=op).content
    head = mesh[: mesh.index(b"end_header")].decode()
    n_vertices = int(head.split("element vertex ")[1].split()[0])
    assert 0 < n_vertices <= lit.sum()
    other = client.get(f"/v1/subjects/s0006/captures/{capture}/normals.png", headers=op)
    assert other.status_code == 404  # the capture is not s0006's


def test_erasure_reports_and_removes_the_subject(client, keys, trained):
    _, walkers = trained
    op = headers(keys, "operator")
    r = client.post(
        "/v1/captures",
        params={"subject": "gone-1", "mode": "enrol"},
        files=multipart(walkers["s0004", "0"]),
        headers=op,
    )
    assert r.status_code == 200, r.text
    report = client.delete("/v1/subjects/gone-1", headers=op)
    assert report.status_code == 200, report.text
    body = report.json()
    assert body["subject_id"] == "gone-1" and body["captures"] == 1 and body["templates"] == 2
    assert body["data_keys_destroyed"] == 1 and len(body["files_deleted"]) == 1
    assert client.get("/v1/subjects/gone-1", headers=op).status_code == 404
    assert client.delete("/v1/subjects/gone-1", headers=op).status_code == 404
