"""``--workers N``: N server processes on one port, each with its own Grounder; a clean shutdown."""

from __future__ import annotations

import signal
import subprocess
import sys

import httpx
import psutil
import pytest

from tests.conftest import REPO_ROOT, free_port, wait_until
from tests.test_server_support import encode, harbour_frame

SERVE = """
import sys
from grounding_service.server.runner import run_server
from grounding_service.server.settings import ServerConfig
from tests.test_server_support import synth_grounder
run_server(ServerConfig(port=int(sys.argv[1]), workers=2, log_level="warning"), synth_grounder)
"""


@pytest.mark.slow
def test_two_worker_processes_serve_one_port_and_stop_cleanly():
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-c", SERVE, str(port)], cwd=REPO_ROOT, stderr=subprocess.PIPE
    )
    url = f"http://127.0.0.1:{port}"
    try:
        ready = 0

        def warm() -> bool:  # consecutive 200s on fresh connections: both workers are warm
            nonlocal ready
            assert process.poll() is None, process.stderr.read().decode()
            try:
                ready = ready + 1 if httpx.get(f"{url}/readyz", timeout=2).status_code == 200 else 0
            except httpx.TransportError:
                ready = 0
            return ready >= 6

        wait_until(warm, 60, "both workers to answer /readyz", poll_s=0.05)
        children = psutil.Process(process.pid).children()
        workers = [c for c in children if any("spawn_main" in part for part in c.cmdline())]
        assert len(workers) == 2  # (the other child is multiprocessing's resource tracker)
        files = {"image": ("f.png", encode(harbour_frame()), "image/png")}
        for _ in range(6):
            response = httpx.post(
                f"{url}/ground", files=files, data={"description": "the yellow patrol boat"}
            )
            assert response.status_code == 200 and response.json()["target"] is not None
        # Whichever worker answers /metrics reports the frames of both (fresh connections spread out).
        for _ in range(4):
            text = httpx.get(f"{url}/metrics").text
            assert 'sgnav_grounded_frames_total{source="http"} 6.0' in text, text[-3000:]
            assert "sgnav_ready 1.0" in text
    finally:
        process.send_signal(signal.SIGINT)
        assert process.wait(30) == 0
    assert not any(w.is_running() for w in workers)
