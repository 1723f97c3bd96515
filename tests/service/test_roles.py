"""Role enforcement per route: every route of the app is in the table, each role gets
in (anything but 401/403) or gets 403, and no key, a wrong, malformed or revoked key 401."""

from __future__ import annotations

import pytest

from facebooth.service import ROUTE_ROLES
from tests.service.conftest import ROLES, headers

# One cheap request per route: enough to pass authentication (then the body or the
# subject is missing: 400/404/422 show the role got in, without running the pipeline).
REQUESTS = {
    ("POST", "/v1/captures"): ("/v1/captures", {}),
    ("POST", "/v1/verify"): ("/v1/verify?subject=nobody", {}),
    ("POST", "/v1/identify-image"): ("/v1/identify-image", {}),
    ("GET", "/v1/subjects"): ("/v1/subjects", {}),
    ("POST", "/v1/subjects"): ("/v1/subjects", {"data": {"subject": "x"}}),
    ("GET", "/v1/subjects/{subject_id}"): ("/v1/subjects/nobody", {}),
    ("DELETE", "/v1/subjects/{subject_id}"): ("/v1/subjects/nobody", {}),
    ("GET", "/v1/subjects/{subject_id}/captures/{capture_id}/{rendering}"): (
        "/v1/subjects/nobody/captures/999999/normals.png",
        {},
    ),
    ("GET", "/v1/events"): ("/v1/events?limit=1", {}),
    ("GET", "/v1/events/stream"): ("/v1/events/stream?timeout_s=0.01", {}),
    ("GET", "/v1/audit"): ("/v1/audit?limit=1", {}),
}


def test_every_v1_route_is_in_the_role_table(client):
    paths = client.get("/openapi.json").json()["paths"]
    routes = {
        (method.upper(), path)
        for path, methods in paths.items()
        if path.startswith("/v1/")
        for method in methods
    }
    assert routes == set(ROUTE_ROLES) == set(REQUESTS)


@pytest.mark.parametrize("route", sorted(REQUESTS))
@pytest.mark.parametrize("role", ROLES)
def test_each_role_gets_in_or_gets_403(client, keys, route, role):
    path, extra = REQUESTS[route]
    r = client.request(route[0], path, headers=headers(keys, role), **extra)
    if role in ROUTE_ROLES[route]:
        assert r.status_code not in (401, 403), r.text
        if route[0] == "GET" and "nobody" not in path:
            assert r.status_code == 200, r.text
    else:
        assert r.status_code == 403, r.text
        assert r.json()["error"]["code"] == "forbidden"


@pytest.mark.parametrize("route", sorted(REQUESTS))
@pytest.mark.parametrize("key", [None, "malformed", "revoked", "wrong"])
def test_without_a_valid_key_every_route_is_401(client, keys, route, key):
    path, extra = REQUESTS[route]
    if key is None:
        sent = {}
    elif key == "wrong":  # a real key id with another secret
        real = keys["operator"]
        sent = {"X-API-Key": real[:-4] + ("AAAA" if not real.endswith("AAAA") else "BBBB")}
    elif key == "malformed":
        sent = {"X-API-Key": "let-me-in"}
    else:
        sent = {"X-API-Key": keys["revoked"]}
    r = client.request(route[0], path, headers=sent, **extra)
    assert r.status_code == 401, r.text
    assert r.json()["error"]["field"] == "X-API-Key"
    assert keys["operator"].split("_")[2] not in r.text  # no secret echoed


def test_a_booth_reads_only_its_own_events(client, keys):
    r = client.get("/v1/events", params={"booth": "another-booth"}, headers=headers(keys, "booth"))
    assert r.status_code == 403
    mine = client.get("/v1/events", headers=headers(keys, "booth")).json()["events"]
    assert all(e["booth_id"] == "booth-1" for e in mine)


def test_a_booth_key_may_not_enrol(client, keys):
    r = client.post(
        "/v1/captures", params={"subject": "x", "mode": "enrol"}, headers=headers(keys, "booth")
    )
    assert r.status_code == 403 and r.json()["error"]["field"] == "mode"
