"""The grounding HTTP API through a real uvicorn server on loopback: results, bad input, sessions, load."""

from __future__ import annotations

import base64
import concurrent.futures
import json
import logging

import httpx
import pytest

from grounding_service.server.settings import ConcurrencyConfig, LimitsConfig, ServerConfig
from services.contract import GroundingResult
from tests.conftest import wait_until
from tests.test_server_support import GatedBackend, encode, harbour_frame, png_bomb, serve, synth_backend

DESCRIPTION = "the yellow patrol boat"


@pytest.fixture(scope="module")
def backend():
    return synth_backend()


@pytest.fixture(scope="module")
def server(backend):
    with serve(ServerConfig(), backend=backend) as running:
        yield running


@pytest.fixture(scope="module")
def client(server):
    with httpx.Client(base_url=server.url, timeout=30) as http:
        yield http


def ground_multipart(client: httpx.Client, image: bytes, **fields: str) -> httpx.Response:
    return client.post("/ground", files={"image": ("frame.png", image, "image/png")}, data=fields)


# --------------------------------------------------------------------------- happy paths
def test_multipart_and_json_give_the_same_contract_result(client):
    frame = encode(harbour_frame())
    first = ground_multipart(client, frame, description=DESCRIPTION)
    assert first.status_code == 200, first.text
    result = GroundingResult.model_validate(first.json())
    assert (result.image.width, result.image.height) == (640, 480)
    assert len(result.z_t) == 8 and result.description == DESCRIPTION
    second = client.post(
        "/ground", json={"image_b64": base64.b64encode(frame).decode(), "description": DESCRIPTION}
    )
    assert second.status_code == 200, second.text
    again = GroundingResult.model_validate(second.json())
    assert again.z_t == result.z_t and again.target == result.target


def test_http_result_equals_the_cli_result_for_the_same_file(client, tmp_path):
    from grounding_service import cli
    from grounding_service.config import GroundingConfig

    path = tmp_path / "frame.png"
    path.write_bytes(encode(harbour_frame(seed=5)))
    (expected,) = cli.run(path, [DESCRIPTION], GroundingConfig(), backend=synth_backend())
    response = ground_multipart(client, path.read_bytes(), description=DESCRIPTION)
    got = GroundingResult.model_validate(response.json())
    assert got.model_dump(exclude={"timings_ms"}) == expected.model_dump(exclude={"timings_ms"})


def test_jpeg_and_data_url_accepted(client):
    jpeg = encode(harbour_frame(seed=3), ".jpg")
    response = client.post(
        "/ground",
        json={
            "image_b64": "data:image/jpeg;base64," + base64.b64encode(jpeg).decode(),
            "description": DESCRIPTION,
        },
    )
    assert response.status_code == 200, response.text


def test_health_docs_and_openapi_offer_both_body_forms(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    ready = client.get("/readyz")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    assert client.get("/docs").status_code == 200
    content = client.get("/openapi.json").json()["paths"]["/ground"]["post"]["requestBody"]["content"]
    assert set(content) == {"multipart/form-data", "application/json"}


# --------------------------------------------------------------------------- bad input, one class each
def _truncated_jpeg() -> bytes:
    jpeg = encode(harbour_frame(), ".jpg")
    return jpeg[: len(jpeg) // 2]


BAD_REQUESTS = {
    "no image": (lambda: {"files": {"description": (None, DESCRIPTION)}}, 422, "image is missing"),
    "image field is text": (
        lambda: {"files": {"image": (None, "abc"), "description": (None, DESCRIPTION)}},
        422,
        "file part",
    ),
    "not an image": (
        lambda: {
            "files": {"image": ("a.txt", b"hello, I am text", "text/plain")},
            "data": {"description": DESCRIPTION},
        },
        415,
        "image",
    ),
    "truncated jpeg": (
        lambda: {
            "files": {"image": ("t.jpg", _truncated_jpeg(), "image/jpeg")},
            "data": {"description": DESCRIPTION},
        },
        422,
        "truncated",
    ),
    "zero bytes": (
        lambda: {"files": {"image": ("e.png", b"", "image/png")}, "data": {"description": DESCRIPTION}},
        422,
        "empty",
    ),
    "20000x20000 png": (
        lambda: {
            "files": {"image": ("bomb.png", png_bomb(), "image/png")},
            "data": {"description": DESCRIPTION},
        },
        413,
        "20000x20000",
    ),
    "wrong content type": (
        lambda: {"content": b"image bytes", "headers": {"content-type": "text/plain"}},
        415,
        "content type",
    ),
    "no content type": (lambda: {"content": b"{}"}, 415, "content type"),
    "invalid base64": (
        lambda: {"json": {"image_b64": "%%%not base64%%%", "description": DESCRIPTION}},
        422,
        "base64",
    ),
    "malformed json": (
        lambda: {"content": b'{"image_b64": ', "headers": {"content-type": "application/json"}},
        400,
        "JSON",
    ),
    "json array": (lambda: {"json": [1, 2]}, 422, "object"),
    "missing image_b64": (lambda: {"json": {"description": DESCRIPTION}}, 422, "image_b64"),
    "unknown json field": (
        lambda: {"json": {"image_b64": "", "description": DESCRIPTION, "pickle": "x"}},
        422,
        "pickle",
    ),
    "missing description": (
        lambda: {"files": {"image": ("f.png", encode(harbour_frame()), "image/png")}},
        422,
        "description",
    ),
    "huge description": (
        lambda: {
            "files": {"image": ("f.png", encode(harbour_frame()), "image/png")},
            "data": {"description": "boat " * 2000},
        },
        422,
        "description",
    ),
    "blank description": (
        lambda: {
            "files": {"image": ("f.png", encode(harbour_frame()), "image/png")},
            "data": {"description": "   ", "session": "asv9"},
        },
        422,
        "description",
    ),
    "bad session id": (
        lambda: {
            "files": {"image": ("f.png", encode(harbour_frame()), "image/png")},
            "data": {"description": DESCRIPTION, "session": "../etc/passwd"},
        },
        422,
        "session",
    ),
    "bad session id json": (
        lambda: {"json": {"image_b64": "", "description": DESCRIPTION, "session": "a b"}},
        422,
        "session",
    ),
    "unknown backend": (
        lambda: {
            "files": {"image": ("f.png", encode(harbour_frame()), "image/png")},
            "data": {"description": DESCRIPTION, "backend": "yolo9000"},
        },
        422,
        "backend",
    ),
    "unknown form field": (
        lambda: {
            "files": {"image": ("f.png", encode(harbour_frame()), "image/png")},
            "data": {"description": DESCRIPTION, "color": "red"},
        },
        422,
        "color",
    ),
    "two images on /ground": (
        lambda: {
            "files": [
                ("image", ("a.png", encode(harbour_frame()), "image/png")),
                ("image", ("b.png", encode(harbour_frame()), "image/png")),
            ],
            "data": {"description": DESCRIPTION},
        },
        422,
        "image",
    ),
    "body over the limit": (
        lambda: {
            "content": b"x" * (LimitsConfig().max_body_bytes + 1),
            "headers": {"content-type": "application/json"},
        },
        413,
        "limit",
    ),
}


@pytest.mark.parametrize("case", list(BAD_REQUESTS), ids=list(BAD_REQUESTS))
def test_malformed_request_is_a_4xx_json_error_naming_the_problem(client, case):
    make, status, needle = BAD_REQUESTS[case]
    response = client.post("/ground", **make())
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] and needle.lower() in error["message"].lower(), error
    # The server keeps serving after every bad request.
    assert ground_multipart(client, encode(harbour_frame()), description=DESCRIPTION).status_code == 200


def test_served_backend_must_match_a_requested_one(client, server):
    other = "hf" if server.service.backend_name == "lite" else "lite"
    response = ground_multipart(client, encode(harbour_frame()), description=DESCRIPTION, backend=other)
    assert response.status_code == 400 and "not served" in response.json()["error"]["message"]
    named = ground_multipart(
        client, encode(harbour_frame()), description=DESCRIPTION, backend=server.service.backend_name
    )
    assert named.status_code == 200


def test_chunked_body_over_the_limit_is_stopped():
    config = ServerConfig(limits=LimitsConfig(max_body_bytes=64 * 1024))
    with serve(config, backend=synth_backend()) as running, httpx.Client(base_url=running.url) as http:
        chunks = (b"x" * 16384 for _ in range(16))  # no Content-Length: counted as it streams
        response = http.post("/ground", content=chunks, headers={"content-type": "application/json"})
        assert response.status_code == 413 and response.json()["error"]["code"] == "payload_too_large"
        assert http.get("/healthz").status_code == 200


def test_unknown_route_and_method_are_json_errors(client):
    missing = client.get("/nope")
    assert missing.status_code == 404 and "no route" in missing.json()["error"]["message"]
    wrong = client.get("/ground")
    assert wrong.status_code == 405 and wrong.json()["error"]["code"] == "method_not_allowed"


# --------------------------------------------------------------------------- batch
def test_batch_keeps_order_and_one_bad_frame_refuses_the_whole_batch(client):
    frames = [encode(harbour_frame(seed=i)) for i in range(3)]
    items = [{"image_b64": base64.b64encode(f).decode()} for f in frames]
    response = client.post(
        "/ground/batch", json={"items": items, "description": DESCRIPTION, "session": "batch1"}
    )
    assert response.status_code == 200, response.text
    results = [GroundingResult.model_validate(r) for r in response.json()["results"]]
    assert len(results) == 3 and all(r.session == "batch1" for r in results)
    singles = [ground_multipart(client, f, description=DESCRIPTION).json()["candidates"] for f in frames]
    assert [r.model_dump()["candidates"] for r in results] == singles
    frames_before = client.get("/sessions/batch1").json()["frames"]
    items[1]["image_b64"] = base64.b64encode(b"GIF89a not supported").decode()
    bad = client.post("/ground/batch", json={"items": items, "description": DESCRIPTION, "session": "batch1"})
    assert bad.status_code == 415 and bad.json()["error"]["field"] == "items.1.image_b64"
    assert client.get("/sessions/batch1").json()["frames"] == frames_before  # nothing half-done
    multipart = client.post(
        "/ground/batch",
        data={"description": DESCRIPTION},
        files=[("image", (f"{i}.png", f, "image/png")) for i, f in enumerate(frames)],
    )
    assert multipart.status_code == 200 and len(multipart.json()["results"]) == 3
    too_many = client.post("/ground/batch", json={"items": items * 10, "description": DESCRIPTION})
    assert too_many.status_code == 422 and "at most" in too_many.json()["error"]["message"]


# --------------------------------------------------------------------------- sessions
def test_session_cache_age_carries_across_calls(client):
    seen = ground_multipart(client, encode(harbour_frame()), description=DESCRIPTION, session="age1").json()
    assert seen["z_t"][0] == 1.0 and seen["z_t"][7] == 0.0, seen["z_t"]
    empty = encode(harbour_frame(target=False))
    missed = ground_multipart(client, empty, session="age1").json()  # description comes from the session
    assert missed["target"] is None
    assert missed["z_t"][0] == 1.0 and 0.0 < missed["z_t"][7] <= 1.0, missed["z_t"]
    assert missed["z_t"][1:5] == seen["z_t"][1:5]  # the cached box, aged
    stateless = ground_multipart(client, empty, description=DESCRIPTION).json()
    assert stateless["z_t"][0] == 0.0  # no session: no cache
    other = ground_multipart(client, empty, description=DESCRIPTION, session="age2").json()
    assert other["z_t"][0] == 0.0  # sessions do not share caches
    info = client.get("/sessions/age1").json()
    assert info["frames"] == 2 and info["description"] == DESCRIPTION and info["expires_in_s"] > 0


def test_session_description_over_http_and_reset_on_change(client):
    put = client.put("/sessions/veh7/description", json={"description": DESCRIPTION})
    assert put.status_code == 200 and put.json()["description"] == DESCRIPTION
    seen = ground_multipart(client, encode(harbour_frame()), session="veh7").json()
    assert seen["description"] == DESCRIPTION and seen["z_t"][0] == 1.0
    changed = client.post("/sessions/veh7/description", json={"description": "the green buoy"})
    assert changed.status_code == 200
    after = ground_multipart(client, encode(harbour_frame(target=False)), session="veh7").json()
    assert (
        after["description"] == "the green buoy" and after["z_t"][0] == 0.0
    )  # the old target's cache is gone
    assert client.delete("/sessions/veh7").status_code == 204
    assert client.get("/sessions/veh7").status_code == 404
    assert client.delete("/sessions/veh7").status_code == 404
    assert ground_multipart(client, encode(harbour_frame()), session="veh7").status_code == 422
    bad = client.put("/sessions/bad%20id/description", json={"description": DESCRIPTION})
    assert bad.status_code == 422 and "session_id" in bad.json()["error"]["message"]
    empty = client.put("/sessions/veh8/description", json={"description": ""})
    assert empty.status_code == 422 and "description" in empty.json()["error"]["message"]


# --------------------------------------------------------------------------- metrics
def test_metrics_count_requests_by_route_and_status_and_time_stages(client):
    ground_multipart(client, encode(harbour_frame()), description=DESCRIPTION)
    client.post("/ground", json={"image_b64": "%%"})
    text = client.get("/metrics").text
    assert 'sgnav_http_requests_total{method="POST",route="/ground",status="200"}' in text
    assert 'route="/ground",status="422"' in text
    assert "sgnav_grounding_stage_duration_seconds_bucket" in text
    assert 'sgnav_http_request_duration_seconds_count{route="/ground"}' in text


# --------------------------------------------------------------------------- readiness, auth, load
def test_readyz_is_503_until_the_backend_is_warm(caplog):
    caplog.set_level(logging.DEBUG, logger="grounding_service")
    gated = GatedBackend(synth_backend(), hold_warmup=True)
    with (
        serve(ServerConfig(), backend=gated, wait_ready=False) as running,
        httpx.Client(base_url=running.url) as http,
    ):
        assert http.get("/healthz").status_code == 200
        ready = http.get("/readyz")
        assert ready.status_code == 503 and ready.headers["retry-after"]
        assert ready.json()["error"]["code"] == "not_ready"
        early = ground_multipart(http, encode(harbour_frame()), description=DESCRIPTION)
        assert early.status_code == 503 and early.headers["retry-after"] and "loading" in early.text
        for _ in range(20):  # clients retrying through the warm-up are expected, not log-worthy errors
            assert ground_multipart(http, encode(harbour_frame()), description=DESCRIPTION).status_code == 503
        assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
        gated.warmup_gate.set()
        assert running.service.settled.wait(30)
        assert http.get("/readyz").status_code == 200
        assert ground_multipart(http, encode(harbour_frame()), description=DESCRIPTION).status_code == 200


def test_bearer_token_is_required_when_configured():
    config = ServerConfig(token="s3cret-token")
    with serve(config, backend=synth_backend()) as running, httpx.Client(base_url=running.url) as http:
        frame = encode(harbour_frame())
        missing = ground_multipart(http, frame, description=DESCRIPTION)
        assert missing.status_code == 401 and missing.headers["www-authenticate"] == "Bearer"
        http.headers["Authorization"] = "Bearer wrong"
        assert ground_multipart(http, frame, description=DESCRIPTION).status_code == 401
        assert http.get("/metrics").status_code == 401
        http.headers["Authorization"] = "Bearer s3cret-token"
        assert ground_multipart(http, frame, description=DESCRIPTION).status_code == 200
        assert http.get("/metrics").status_code == 200
        del http.headers["Authorization"]
        assert http.get("/healthz").status_code == 200 and http.get("/readyz").status_code == 200


def test_overload_answers_503_with_retry_after_and_the_event_loop_stays_free():
    gated = GatedBackend(synth_backend(), hold_detect=True)
    config = ServerConfig(concurrency=ConcurrencyConfig(max_concurrency=1, max_queue=1, retry_after_s=2))
    frame = encode(harbour_frame())
    with serve(config, backend=gated) as running, httpx.Client(base_url=running.url, timeout=30) as http:
        gated.detect_gate.set()
        assert ground_multipart(http, frame, description=DESCRIPTION).status_code == 200  # compiles prompts
        gated.detect_gate.clear()
        with concurrent.futures.ThreadPoolExecutor(2) as pool:
            held = [pool.submit(ground_multipart, http, frame, description=DESCRIPTION) for _ in range(2)]
            assert gated.detect_entered.acquire(timeout=30)  # one is in the model, the other queued

            def both_admitted() -> bool:
                assert not held[0].done() and not held[1].done()
                return running.service.admission.admitted >= 2

            wait_until(both_admitted, 30, "both held requests to be admitted", poll_s=0.001)
            refused = ground_multipart(http, frame, description=DESCRIPTION)
            assert refused.status_code == 503 and refused.headers["retry-after"] == "2"
            assert refused.json()["error"]["code"] == "overloaded"
            assert (
                http.get("/healthz", timeout=2).status_code == 200
            )  # the model call does not block the loop
            gated.detect_gate.set()
            assert [f.result().status_code for f in held] == [200, 200]
        assert gated.peak_active == 1
        assert "sgnav_overload_rejections_total 1.0" in http.get("/metrics").text


def test_error_bodies_are_json_objects_with_code_and_message(client):
    response = client.post("/ground", content=b"\x00\x01", headers={"content-type": "image/png"})
    body = json.loads(response.text)
    assert set(body) == {"error"} and {"code", "message"} <= set(body["error"])
