"""Fault: ``sgnav serve`` is killed during a client's stream of requests and restarted.

The client must see clean transport errors (connection refused / reset) or JSON 503s, never a
malformed answer, then success again; the restarted server starts from clean session state.
"""

from __future__ import annotations

import base64
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import httpx
import pytest

from services.contract import GroundingResult
from tests.conftest import SGNAV_EXE, free_port, wait_until
from tests.test_server_support import encode, harbour_frame

DESCRIPTION = "the yellow patrol boat"
SESSION = "fault1"
START_TIMEOUT_S = 90.0
#: Exceptions a client may see while the server is down or dies mid-request.
#: A client's pause before retrying after an error (shorter than the server's Retry-After, to probe hard).
RETRY_PAUSE_S = 0.02
TRANSPORT_ERRORS = (httpx.ConnectError, httpx.RemoteProtocolError, httpx.ReadError, httpx.WriteError)


def _lite_weights_present() -> bool:
    from grounding_service.lite.config import LiteConfig

    return LiteConfig().weights.is_file()


def start_server(port: int, log_file: IO[bytes]) -> subprocess.Popen:
    # The log goes to a file, not a pipe nobody reads: a full pipe would block the server's writes.
    return subprocess.Popen(
        [SGNAV_EXE, "serve", "--port", str(port), "--backend", "lite", "--log-level", "warning"],
        stdout=subprocess.DEVNULL,
        stderr=log_file,
        start_new_session=True,
    )


def wait_ready(url: str, process: subprocess.Popen, log_path: Path) -> None:
    """Poll /readyz as a deployment's health check would, until 200 (or the process dies)."""

    def ready() -> bool:
        assert process.poll() is None, log_path.read_text()[-2000:]
        try:
            return httpx.get(f"{url}/readyz", timeout=1).status_code == 200
        except httpx.TransportError:
            return False

    wait_until(ready, START_TIMEOUT_S, "the server to become ready", poll_s=0.1)


@dataclass
class Client:
    """Streams /ground requests of one session, recording every outcome in order."""

    url: str
    outcomes: list[str] = field(default_factory=list)
    results: list[GroundingResult] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        body = {
            "image_b64": base64.b64encode(encode(harbour_frame())).decode(),
            "description": DESCRIPTION,
            "session": SESSION,
        }
        with httpx.Client(base_url=self.url, timeout=10) as http:
            while not self.stop.is_set():
                try:
                    response = http.post("/ground", json=body)
                except httpx.HTTPError as error:  # recorded, not raised: the assertions judge them all
                    self.outcomes.append(type(error).__name__)
                    time.sleep(RETRY_PAUSE_S)
                    continue
                if response.status_code == 200:
                    self.results.append(GroundingResult.model_validate_json(response.content))
                    self.outcomes.append("ok")
                else:
                    error = response.json()["error"]  # any non-200 must be a JSON error
                    assert response.status_code == 503 and error["code"] == "not_ready", response.text
                    self.outcomes.append("not_ready")
                    time.sleep(RETRY_PAUSE_S)

    def count(self, outcome: str) -> int:
        return self.outcomes.count(outcome)

    def wait_for(self, predicate, timeout: float = START_TIMEOUT_S) -> None:
        wait_until(predicate, timeout, "the client's outcomes", detail=lambda: self.outcomes[-20:])


@pytest.mark.slow
@pytest.mark.skipif(not _lite_weights_present(), reason="the lite backend's weights are not built yet")
def test_kill_and_restart_gives_clean_errors_then_success(tmp_path):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    log_path = tmp_path / "serve.log"
    log_file = log_path.open("wb")
    process = start_server(port, log_file)
    client = Client(url)
    worker = threading.Thread(target=client.run, daemon=True)
    try:
        wait_ready(url, process, log_path)
        worker.start()
        client.wait_for(lambda: client.count("ok") >= 5)
        os.killpg(process.pid, signal.SIGKILL)  # no graceful shutdown
        process.wait(10)
        client.wait_for(lambda: client.count("ConnectError") >= 3)
        served_before = client.count("ok")
        process = start_server(port, log_file)
        client.wait_for(lambda: client.count("ok") >= served_before + 5)
        client.stop.set()
        worker.join(15)
        with httpx.Client(base_url=url) as http:
            info = http.get(f"/sessions/{SESSION}").json()
    finally:
        client.stop.set()
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGTERM)
            process.wait(15)
        log_file.close()
    outcomes = client.outcomes
    first_error = next(i for i, o in enumerate(outcomes) if o != "ok")
    last_error = max(i for i, o in enumerate(outcomes) if o != "ok")
    assert set(outcomes[:first_error]) == {"ok"} and set(outcomes[last_error + 1 :]) == {"ok"}
    assert set(outcomes[first_error : last_error + 1]) <= {
        "ok",
        "not_ready",
        *[e.__name__ for e in TRANSPORT_ERRORS],
    }
    # The restarted server remembers nothing of the old process: its count starts again from zero.
    after_restart = len(outcomes) - last_error - 1
    assert info["description"] == DESCRIPTION and info["frames"] == after_restart
    assert all(r.session == SESSION and len(r.z_t) == 8 for r in client.results)
    # The first answer after the restart equals the very first one: same frame, same fresh session.
    assert client.results[served_before].model_dump(exclude={"timings_ms"}) == client.results[0].model_dump(
        exclude={"timings_ms"}
    )
