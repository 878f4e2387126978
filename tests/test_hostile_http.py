"""Hostile HTTP clients against a real uvicorn server on loopback: every case is a 4xx (or a closed
connection), never a 500, and the server keeps grounding.

Deep JSON, 5000-digit numbers, lone surrogates, disconnects mid-body, slow heads and bodies, oversized
heads, a connection flood, a stuck model call, crafted images inside a batch; then property-based fuzzing
(hypothesis, bounded) of the JSON and multipart parsers.
"""

from __future__ import annotations

import base64
import contextlib
import json
import logging
import socket
import time

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grounding_service.server.settings import ConcurrencyConfig, HttpConfig, ServerConfig
from tests.test_hostile_images import jpeg_bomb
from tests.test_server_support import GatedBackend, encode, harbour_frame, png_bomb, serve, synth_backend

DESCRIPTION = "the yellow patrol boat"
#: Short deadlines so that the slow-client cases take a second, not the defaults' 10-30 s.
FAST = HttpConfig(header_timeout_s=0.5, body_timeout_s=0.5, max_header_bytes=8 * 1024, max_connections=64)
FUZZ = settings(max_examples=60, deadline=None, database=None, suppress_health_check=list(HealthCheck))


class Records(logging.Handler):
    """Log records of the server's and uvicorn's loggers (uvicorn's do not reach pytest's caplog)."""

    LOGGERS = ("sgnav", "uvicorn", "uvicorn.error", "grounding_service")

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)

    def at_least(self, level: int) -> list[str]:
        return [f"{r.name} {r.levelname} {r.getMessage()[:200]}" for r in self.records if r.levelno >= level]


@pytest.fixture(scope="module")
def running():
    with serve(ServerConfig(http=FAST), backend=synth_backend()) as server:
        yield server


@pytest.fixture
def records():
    handler = Records()
    loggers = [logging.getLogger(name) for name in Records.LOGGERS]
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.addHandler(handler)
        logger.setLevel(logging.DEBUG)
    yield handler
    for logger, level in zip(loggers, levels, strict=True):
        logger.removeHandler(handler)
        logger.setLevel(level)


@pytest.fixture(scope="module")
def client(running):
    with httpx.Client(base_url=running.url, timeout=30) as http:
        yield http


def address(running) -> tuple[str, int]:
    return "127.0.0.1", int(running.url.rsplit(":", 1)[1])


def still_grounds(client: httpx.Client) -> None:
    frame = encode(harbour_frame())
    response = client.post(
        "/ground", files={"image": ("f.png", frame, "image/png")}, data={"description": DESCRIPTION}
    )
    assert response.status_code == 200, response.text


def statuses(client: httpx.Client) -> dict[str, float]:
    counts: dict[str, float] = {}
    for line in client.get("/metrics").text.splitlines():
        if line.startswith("sgnav_http_requests_total{"):
            status = line.split('status="')[1].split('"')[0]
            counts[status] = counts.get(status, 0) + float(line.rsplit(" ", 1)[1])
    return counts


def read_until_closed(sock: socket.socket, limit_s: float) -> tuple[bytes, float]:
    """Everything the server sends until it closes the connection (or ``limit_s``), and when it closed."""
    sock.settimeout(limit_s)
    started, data = time.monotonic(), b""
    with contextlib.suppress(TimeoutError, ConnectionResetError):
        while chunk := sock.recv(65536):
            data += chunk
    return data, time.monotonic() - started


# --------------------------------------------------------------------------- JSON
#: Body -> what the error message must say (the JSON parser's problem: 400 on every route). The
#: bodies that are valid JSON with a bad field get a 422 naming a field instead.
JSON_CASES = {
    "nested 100,000 deep": (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    "object nested deep": (
        b'{"image_b64": "x", "description": ' + b'{"a":' * 50_000 + b"}" * 50_001,
        "deeply",
    ),
    "5000-digit integer": (b'{"image_b64": "x", "description": ' + b"7" * 5000 + b"}", "too long"),
    "lone surrogate escape": (b'{"image_b64": "x", "description": "the \\ud800 boat"}', "surrogate"),
    "lone low surrogate": (b'{"image_b64": "x", "description": "\\udc00"}', "unicode"),
    "surrogate as UTF-8 bytes": (b'{"image_b64": "x", "description": "\xed\xa0\x80"}', "UTF-8"),
    "not UTF-8 at all": (b'{"image_b64": "x", "description": "\xff\xfe"}', "UTF-8"),
    "5000-digit float": (b'{"image_b64": "x", "description": 0.' + b"7" * 5000 + b"}", None),
    "NaN": (b'{"image_b64": "x", "description": NaN}', None),
    "a string, not an object": (b'"just a string"', None),
}


@pytest.mark.parametrize("case", list(JSON_CASES), ids=list(JSON_CASES))
@pytest.mark.parametrize("path", ["/ground", "/ground/batch", "/sessions/hostile1/description"])
def test_hostile_json_is_a_4xx_naming_the_problem(client, case, path):
    body, needle = JSON_CASES[case]
    response = client.post(path, content=body, headers={"content-type": "application/json"})
    error = response.json()["error"]
    if needle is None:
        assert response.status_code == 422 and error["field"], response.text
    else:
        assert response.status_code == 400, response.text
        assert "not valid JSON" in error["message"] and needle.lower() in error["message"].lower(), error


def test_a_lone_surrogate_from_python_callers_is_refused_too(running):
    from grounding_service.server.errors import RequestInputError

    with pytest.raises(RequestInputError, match="surrogate"):
        running.service.sessions.set_description("hostile2", "the \ud800 boat")
    with pytest.raises(RequestInputError, match="surrogate"):
        running.service.sessions.ground(harbour_frame(), "the \udfff boat", "hostile2")


# --------------------------------------------------------------------------- disconnects and slow clients
PART_START = (
    b'--xyz\r\nContent-Disposition: form-data; name="image"; filename="f.png"\r\n'
    b"Content-Type: image/png\r\n\r\n"
)


def test_a_client_disconnecting_mid_body_is_recorded_as_such_not_as_a_500(running, client, records):
    before = statuses(client)
    for path, method in (
        ("/ground", "POST"),
        ("/ground/batch", "POST"),
        ("/sessions/gone1/description", "PUT"),
    ):
        for content_type in ("application/json", "multipart/form-data; boundary=xyz"):
            with socket.create_connection(address(running)) as sock:
                sock.sendall(
                    f"{method} {path} HTTP/1.1\r\nHost: x\r\nContent-Type: {content_type}\r\n"
                    "Content-Length: 100000\r\n\r\n".encode()
                    + (PART_START if content_type.startswith("multipart") else b'{"image_b64": "')
                    + b"A" * 500
                )
                time.sleep(0.05)
    deadline = time.monotonic() + 5
    while statuses(client).get("499", 0) - before.get("499", 0) < 6 and time.monotonic() < deadline:
        time.sleep(0.05)
    after = statuses(client)
    assert after.get("499", 0) - before.get("499", 0) == 6, after
    assert after.get("500", 0) == before.get("500", 0)
    assert not records.at_least(logging.WARNING), records.at_least(logging.WARNING)
    debug = [r for r in records.records if "disconnected" in r.getMessage()]
    assert len(debug) == 6 and all(r.levelno == logging.DEBUG for r in debug)
    still_grounds(client)


def test_slow_heads_are_closed_and_slow_bodies_answered_408(running, client):
    with socket.create_connection(address(running)) as silent:
        data, took = read_until_closed(silent, 5)
        assert data == b"" and took < 3  # a connection that never sends a byte
    with socket.create_connection(address(running)) as slowloris:
        slowloris.sendall(b"POST /ground HTTP/1.1\r\nHost: x\r\n")
        for _ in range(3):  # one header line now and then: the deadline is for the whole head
            time.sleep(0.2)
            with contextlib.suppress(OSError):
                slowloris.sendall(b"X-Slow: 1\r\n")
        data, took = read_until_closed(slowloris, 5)
        assert data == b"" and took < 3
    with socket.create_connection(address(running)) as slow_body:
        slow_body.sendall(
            b"POST /ground HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            b"Content-Length: 5000\r\n\r\n{"
        )
        data, _ = read_until_closed(slow_body, 5)
        assert (
            data.startswith(b"HTTP/1.1 408") and b"request_timeout" in data and b"connection: close" in data
        )
    still_grounds(client)


def test_a_kept_alive_connection_gets_a_fresh_head_deadline(running):
    with socket.create_connection(address(running)) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        sock.settimeout(5)
        assert sock.recv(65536).startswith(b"HTTP/1.1 200")
        sock.sendall(b"GET /healthz HTTP/1.1\r\n")  # the second request's head never ends
        data, took = read_until_closed(sock, 5)
        assert data == b"" and took < 3


def test_oversized_heads_get_431(running, client):
    for head in (
        b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 20_000 + b"\r\n\r\n",
        b"GET /healthz HTTP/1.1\r\nHost: x\r\n" + b"X-Many: 1\r\n" * 2000 + b"\r\n",
        b"GET /" + b"a" * 20_000 + b" HTTP/1.1\r\nHost: x\r\n\r\n",
    ):
        with socket.create_connection(address(running)) as sock:
            sock.sendall(head)
            data, _ = read_until_closed(sock, 5)
            assert data.startswith(b"HTTP/1.1 431"), data[:100]
    still_grounds(client)


def test_connections_beyond_the_cap_get_503_and_the_server_recovers():
    config = ServerConfig(http=HttpConfig(header_timeout_s=1.0, max_connections=4))
    with serve(config, backend=synth_backend()) as server:
        socks = [socket.create_connection(address(server)) for _ in range(4)]
        try:
            time.sleep(0.1)
            with httpx.Client(base_url=server.url) as http:
                assert http.get("/healthz").status_code == 503  # uvicorn's answer beyond limit_concurrency
        finally:
            for sock in socks:
                sock.close()
        time.sleep(0.2)
        with httpx.Client(base_url=server.url) as http:
            assert http.get("/healthz").status_code == 200


# --------------------------------------------------------------------------- images inside requests
def test_crafted_images_in_a_batch_refuse_it_before_anything_is_grounded(client):
    good = base64.b64encode(encode(harbour_frame())).decode()
    for bomb, status in ((jpeg_bomb(), 413), (png_bomb(), 413), (b"\x89PNG\r\n\x1a\n" + b"\x00" * 30, 422)):
        items = [{"image_b64": good}, {"image_b64": base64.b64encode(bomb).decode()}, {"image_b64": good}]
        response = client.post(
            "/ground/batch", json={"items": items, "description": DESCRIPTION, "session": "batchbomb"}
        )
        assert response.status_code == status, response.text
        assert response.json()["error"]["field"] == "items.1.image_b64"
        assert client.get("/sessions/batchbomb").status_code == 404  # not even the first frame was grounded
    multipart = client.post(
        "/ground",
        files={"image": ("bomb.jpg", jpeg_bomb(), "image/jpeg")},
        data={"description": DESCRIPTION},
    )
    assert multipart.status_code == 413 and "65500x65500" in multipart.json()["error"]["message"]
    still_grounds(client)


# --------------------------------------------------------------------------- stuck model calls
def test_readyz_turns_503_while_a_model_call_is_stuck():
    gated = GatedBackend(synth_backend(), hold_detect=True)
    config = ServerConfig(concurrency=ConcurrencyConfig(stuck_after_s=0.3))
    with serve(config, backend=gated) as server, httpx.Client(base_url=server.url, timeout=30) as http:
        assert http.get("/readyz").status_code == 200
        import threading

        frame = encode(harbour_frame())
        held = threading.Thread(
            target=lambda: http.post(
                "/ground", files={"image": ("f.png", frame, "image/png")}, data={"description": DESCRIPTION}
            )
        )
        held.start()
        assert gated.detect_entered.acquire(timeout=10)
        time.sleep(0.5)
        stuck = http.get("/readyz")
        assert stuck.status_code == 503 and stuck.json()["error"]["code"] == "stuck"
        assert "sgnav_ready 0.0" in http.get("/metrics").text
        gated.detect_gate.set()
        held.join(10)
        assert http.get("/readyz").status_code == 200


# --------------------------------------------------------------------------- docs behind the token
def test_docs_are_public_by_default_and_behind_the_token_with_the_flag():
    with (
        serve(ServerConfig(token="t0ken"), backend=synth_backend()) as server,
        httpx.Client(base_url=server.url) as http,
    ):
        assert http.get("/docs").status_code == 200 and http.get("/openapi.json").status_code == 200
        assert http.get("/ground").status_code == 401
    config = ServerConfig(token="t0ken", public_docs=False)
    with serve(config, backend=synth_backend()) as server, httpx.Client(base_url=server.url) as http:
        for path in ("/docs", "/redoc", "/openapi.json"):
            assert http.get(path).status_code == 401, path
        assert http.get("/readyz").status_code == 200 and http.get("/healthz").status_code == 200
        http.headers["Authorization"] = "Bearer t0ken"
        assert http.get("/openapi.json").status_code == 200


# --------------------------------------------------------------------------- property-based fuzzing
JSON_SCALARS = (
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=40)
)
JSON_VALUES = st.recursive(
    JSON_SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=4),
    max_leaves=12,
)
KEYS = st.sampled_from(["image_b64", "description", "session", "backend", "items", "x"])
BODIES = st.dictionaries(KEYS, JSON_VALUES, max_size=5) | JSON_VALUES


@FUZZ
@given(body=BODIES, path=st.sampled_from(["/ground", "/ground/batch", "/sessions/fuzz1/description"]))
def test_fuzzed_json_bodies_never_get_a_5xx(client, body, path):
    response = client.post(
        path, content=json.dumps(body).encode(), headers={"content-type": "application/json"}
    )
    assert response.status_code < 500, response.text
    assert set(response.json()) == {"error"} or response.status_code == 200


@FUZZ
@given(
    raw=st.binary(max_size=300),
    path=st.sampled_from(["/ground", "/ground/batch", "/sessions/fuzz2/description"]),
)
def test_fuzzed_raw_json_bytes_never_get_a_5xx(client, raw, path):
    response = client.post(path, content=raw, headers={"content-type": "application/json"})
    assert response.status_code < 500, response.text


@FUZZ
@given(
    parts=st.lists(
        st.tuples(
            st.sampled_from(["image", "description", "session", "backend", "other"]),
            st.binary(max_size=64) | st.just(jpeg_bomb()) | st.just(png_bomb(64, 64)),
            st.booleans(),
        ),
        max_size=4,
    ),
    path=st.sampled_from(["/ground", "/ground/batch"]),
)
def test_fuzzed_multipart_bodies_never_get_a_5xx(client, parts, path):
    files = [
        (name, ("f.bin", data, "application/octet-stream") if as_file else (None, data))
        for name, data, as_file in parts
    ]
    response = client.post(path, files=files or {"x": (None, b"")})
    assert response.status_code < 500, response.text


@FUZZ
@given(
    boundary=st.text(st.sampled_from("abcXYZ-_=0"), min_size=1, max_size=20),
    raw=st.binary(max_size=300),
)
def test_fuzzed_raw_multipart_never_gets_a_5xx(client, boundary, raw):
    response = client.post(
        "/ground", content=raw, headers={"content-type": f"multipart/form-data; boundary={boundary}"}
    )
    assert response.status_code < 500, response.text


def test_after_the_barrage_no_500_was_counted(client):
    assert statuses(client).get("500", 0) == 0
    still_grounds(client)
