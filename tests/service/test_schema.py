"""schemathesis against /openapi.json: generated requests never get a 5xx, and every
answer (status, content type, body) conforms to the schema. Bounded: a few operations
with a key that may call them, a few examples each."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings

from tests.service.conftest import headers

# (path, method, role, content checked): reads of every kind, the paged and filtered
# lists, and one upload. An upload's bytes are schema-valid whatever they hold, and
# refusing bytes that are not an image is right: there the check that schema-valid
# requests are accepted does not apply (no 5xx and conforming answers still do).
OPERATIONS = [
    ("/healthz", "GET", "operator", True),
    ("/v1/subjects", "GET", "operator", True),
    ("/v1/subjects/{subject_id}", "GET", "operator", True),
    ("/v1/events", "GET", "auditor", True),
    ("/v1/audit", "GET", "auditor", True),
    ("/v1/identify-image", "POST", "booth", False),
]


@pytest.fixture(scope="module")
def api_schema(client):
    import schemathesis

    return schemathesis.openapi.from_asgi("/openapi.json", client.app)


@pytest.mark.parametrize("path, method, role, content_checked", OPERATIONS)
def test_generated_requests_conform(api_schema, keys, path, method, role, content_checked):
    from schemathesis.specs.openapi.checks import positive_data_acceptance

    operation = api_schema[path][method]
    sent = headers(keys, role)
    excluded = [] if content_checked else [positive_data_acceptance]

    @given(case=operation.as_strategy())
    @settings(
        max_examples=12,
        deadline=None,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def run(case):
        case.call_and_validate(headers=sent, excluded_checks=excluded)

    run()
