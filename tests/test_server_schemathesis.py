"""Property-based fuzzing of the live server from its own OpenAPI spec: no generated request gets a 5xx."""

from __future__ import annotations

import collections

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable

from grounding_service.server.settings import ServerConfig
from tests.test_server_support import serve, synth_backend

schemathesis = pytest.importorskip("schemathesis")

#: Generated cases per operation and generation mode (positive: schema-valid, negative: schema-violating);
#: the grounding operations, which parse images, get twice as many.
EXAMPLES_PER_MODE = 32
MIN_TOTAL_CASES = 500


def fuzz(operation, mode, url: str, counts: collections.Counter[str], failures: list[str]) -> None:
    """Send generated requests for one operation; record any 5xx."""

    @settings(
        max_examples=EXAMPLES_PER_MODE * (2 if operation.path.startswith("/ground") else 1),
        deadline=None,
        database=None,
        derandomize=True,  # the same cases every run
        suppress_health_check=list(HealthCheck),
    )
    @given(case=operation.as_strategy(generation_mode=mode))
    def check(case) -> None:
        counts[operation.label] += 1
        response = case.call(base_url=url, timeout=30)
        if response.status_code >= 500:
            failures.append(f"{operation.label}: {response.status_code} {response.text[:200]}")

    try:
        check()
    except Unsatisfiable:
        # An operation without parameters or body (GET /healthz) has nothing to violate.
        if mode.is_positive:
            raise


@pytest.mark.slow
def test_generated_requests_never_get_a_server_error():
    from schemathesis import GenerationMode

    counts: collections.Counter[str] = collections.Counter()
    failures: list[str] = []
    with serve(ServerConfig(), backend=synth_backend()) as running:
        schema = schemathesis.openapi.from_url(f"{running.url}/openapi.json")
        operations = [result.ok() for result in schema.get_all_operations()]
        assert len(operations) >= 9, [op.label for op in operations]
        for operation in operations:
            for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
                fuzz(operation, mode, running.url, counts, failures)
        with httpx.Client(base_url=running.url) as http:
            assert http.get("/readyz").status_code == 200  # still serving after the barrage
    assert not failures, failures[:5]
    assert sum(counts.values()) >= MIN_TOTAL_CASES, counts
