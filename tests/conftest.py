"""Shared test fixtures: repository paths, ../shared, free ports, the sgnav executable, polling."""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DIR = (REPO_ROOT / ".." / "shared").resolve()
SGNAV_EXE = str(Path(sys.executable).with_name("sgnav"))


def free_port() -> int:
    """A TCP port that is free on 127.0.0.1 right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_until(
    predicate: Callable[[], object],
    timeout_s: float,
    what: str,
    poll_s: float = 0.02,
    detail: Callable[[], object] | None = None,
) -> None:
    """Poll ``predicate`` until it is true; fail naming ``what`` after ``timeout_s`` seconds.

    The one way tests wait for a condition (never a bare sleep to synchronise). An exception from
    ``predicate`` (say, an assertion that a process is still alive) ends the wait at once. ``detail``
    adds context to the failure (a log tail, the last outcomes).
    """
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            extra = f": {detail()}" if detail is not None else ""
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}{extra}")
        time.sleep(poll_s)


@pytest.fixture
def shared_dir() -> Path:
    """../shared beside the project; tests that need it skip with the reason when it is absent."""
    if not SHARED_DIR.is_dir():
        pytest.skip(f"../shared is absent ({SHARED_DIR}); this check needs the project's shared material")
    return SHARED_DIR
