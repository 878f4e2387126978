"""The runtime control client against a real simulator service, real Zenoh peers and a real
grounding server process (``sgnav serve``) that the tests kill and restart."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from services import contract as c
from services.bus import BusConfig, open_session
from tests.conftest import free_port, wait_until

DESCRIPTION = "Go to the magenta target point."


class Sim:
    """A real simulator service (``SimService``) in a thread, listening on ``endpoint``."""

    def __init__(self, endpoint: str, mode: str, seed: int = 3) -> None:
        from sim_service.service import SimService, SimServiceConfig

        config = SimServiceConfig(
            task=1,
            seed=seed,
            mode=mode,
            linger_s=0.0,
            bus=BusConfig(listen=[endpoint]),
        )
        self.service = SimService(config)
        self.thread = threading.Thread(target=self.service.run, daemon=True)
        self.thread.start()
        assert self.service.ready.wait(30), "simulator did not come up"

    def stop(self) -> None:
        self.service.stop()
        self.thread.join(10)


class Commands:
    """Every Command published on the bus for ``asv0``, with its arrival time.

    The bus callback only stores the payload and its arrival time; ``items`` decodes (in the test's thread).
    """

    def __init__(self, endpoint: str) -> None:
        self._received: list[tuple[float, bytes]] = []
        self._decoded: list[tuple[float, c.Command]] = []
        self._bus = contextlib.ExitStack()
        session = self._bus.enter_context(open_session(BusConfig(connect=[endpoint])))
        received = self._received
        session.declare_subscriber(
            c.command_key("asv0"), lambda s: received.append((time.monotonic(), s.payload.to_bytes()))
        )

    @property
    def items(self) -> list[tuple[float, c.Command]]:
        """(arrival time, command) of every command so far, in arrival order."""
        new = self._received[len(self._decoded) :]
        self._decoded.extend((t, c.decode_message(c.Command, payload)) for t, payload in new)
        return list(self._decoded)

    def sources(self) -> list[str]:
        return [command.source for _, command in self.items]

    def close(self) -> None:
        self._bus.close()


def _client(endpoint: str, model: Any, **overrides: Any) -> Any:
    from control_client.client import ControlClient, ControlConfig

    link = overrides.pop("link", None)
    config = ControlConfig(description=DESCRIPTION, bus=BusConfig(connect=[endpoint]), **overrides)
    return ControlClient(config, model=model, link=link)


def _start(client: Any) -> threading.Thread:
    thread = threading.Thread(target=client.run, daemon=True)
    thread.start()
    return thread


@pytest.fixture(scope="module")
def policy() -> Any:
    from control_client.policies import load_policy

    return load_policy("sgnav", 0)


@pytest.fixture(scope="module")
def grounder() -> Any:
    from grounding_service.pipeline import Grounder

    g = Grounder()
    g.warmup()
    return g


def test_lockstep_answers_each_state_once_and_is_deterministic(policy: Any, grounder: Any) -> None:
    from control_client.grounding_link import InprocGrounding

    runs = []
    for _ in range(2):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        sim = Sim(endpoint, "lockstep")
        commands = Commands(endpoint)
        client = _client(endpoint, policy, lockstep=True, max_steps=25, link=InprocGrounding(grounder))
        client.run()
        wait_until(lambda commands=commands: len(commands.items) >= 26, 5, "the final command")
        sim.stop()
        commands.close()
        answered = [cmd for _, cmd in commands.items if cmd.source == "policy"]
        # One command per state, in order. The first state went out before the client subscribed, so the
        # client asked the simulator to restart the episode (same seed: same episode, next seq).
        first = answered[0].seq
        assert [cmd.seq for cmd in answered] == list(range(first, first + 25))
        # The final zero-speed command either answers the next state (one more step) or repeats the last seq.
        assert sim.service.stats.steps + sim.service.stats.out_of_sequence_commands == 26
        # steps 0, 5, 10, 15, 20; a restart asked for after a mid-episode stall (a loaded machine) runs
        # the episode from step 0 again, which adds at most one refresh
        assert 5 <= client.stats["grounded"] <= 5 + client.stats["episode_restarts"]
        last = commands.items[-1][1]
        assert (last.source, last.v_cmd, last.delta) == ("shutdown", 0.0, 0.0)
        runs.append([(cmd.delta, cmd.v_cmd) for cmd in answered])
    assert runs[0] == runs[1]


@pytest.fixture()
def grounding_server(tmp_path: Path) -> Iterator[Any]:
    """A real ``sgnav serve`` process that a test may kill and restart."""

    class Server:
        def __init__(self) -> None:
            self.port = free_port()
            self.url = f"http://127.0.0.1:{self.port}"
            self.process: subprocess.Popen | None = None

        def start(self) -> None:
            import httpx

            self.process = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "sgnav.cli",
                    "serve",
                    "--host",
                    "127.0.0.1",
                    "--port",
                    str(self.port),
                    "--backend",
                    "lite",
                ],
                stdout=subprocess.DEVNULL,
                stderr=open(tmp_path / "serve.log", "ab"),  # noqa: SIM115
            )

            def ready() -> bool:
                assert self.process is not None and self.process.poll() is None, (
                    tmp_path / "serve.log"
                ).read_text()
                try:
                    return httpx.get(f"{self.url}/readyz", timeout=1.0).status_code == 200
                except httpx.HTTPError:
                    return False

            wait_until(ready, 60, "sgnav serve to be ready")

        def kill(self) -> None:
            assert self.process is not None
            self.process.kill()
            self.process.wait(10)

    server = Server()
    server.start()
    yield server
    if server.process is not None and server.process.poll() is None:
        server.kill()


@pytest.mark.slow
def test_grounding_server_killed_ages_out_safe_stops_and_resumes(policy: Any, grounding_server: Any) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = Sim(endpoint, "realtime")
    commands = Commands(endpoint)
    client = _client(
        endpoint, policy, grounding=grounding_server.url, safe_stop_after_s=1.0, grounding_timeout_s=0.5
    )
    thread = _start(client)
    try:
        wait_until(lambda: client.stats["grounded"] >= 3 and client.target.valid, 30, "a grounded target")
        # On a loaded machine a slow answer can already cost a target (and a safe stop) before the kill:
        # only what follows the kill is this test's.
        stops_before = client.stats["safe_stops"]
        grounding_server.kill()
        killed = time.monotonic()

        def stops_after_kill() -> list[float]:
            return [t for t, cmd in list(commands.items) if cmd.source == "safe_stop" and t >= killed]

        wait_until(lambda: stops_after_kill(), 10, "a safe stop after the kill")
        first_stop = stops_after_kill()[0]
        assert first_stop - killed >= 1.0  # the cached target first ages out, then 1 s without one
        assert client.stats["grounding_errors"] >= 1 and client.stats["safe_stops"] == stops_before + 1
        assert all(cmd.v_cmd == 0.0 for _, cmd in commands.items if cmd.source == "safe_stop")
        # Until the server is back the client keeps commanding zero speed at the control rate.
        stopped = len(commands.items)
        wait_until(lambda: len(commands.items) >= stopped + 5, 5, "safe-stop commands at control rate")
        assert commands.items[-1][1].source == "safe_stop"
        grounding_server.start()
        restarted = len(commands.items)
        wait_until(
            lambda: any(cmd.source == "policy" for _, cmd in commands.items[restarted:]),
            30,
            "policy resuming",
        )
        assert client.stats["resumed"] == 1
    finally:
        client.stop()
        thread.join(10)
        sim.stop()
        commands.close()
    assert commands.items[-1][1].source == "shutdown"


def test_reconnects_when_the_simulator_peer_restarts(policy: Any) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = Sim(endpoint, "lockstep")
    client = _client(endpoint, policy, lockstep=True, grounding="http://127.0.0.1:9", grounding_timeout_s=0.2)
    thread = _start(client)
    try:
        wait_until(lambda: sim.service.stats.steps >= 5, 20, "the first simulator to be driven")
        sim.stop()
        sim = Sim(endpoint, "lockstep", seed=4)
        wait_until(lambda: sim.service.stats.steps >= 5, 20, "the restarted simulator to be driven")
    finally:
        client.stop()
        thread.join(10)
        sim.stop()
    assert not thread.is_alive()


def test_sigterm_sends_a_final_zero_command_and_exits_cleanly(tmp_path: Path) -> None:
    from control_client.policies import shipped_checkpoint_dir

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = Sim(endpoint, "lockstep")
    commands = Commands(endpoint)
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sgnav.cli",
            "control",
            "run",
            "--description",
            DESCRIPTION,
            "--lockstep",
            "--grounding",
            "http://127.0.0.1:9",
            "--grounding-timeout-s",
            "0.2",
            "--connect",
            endpoint,
            "--checkpoint-dir",
            str(shipped_checkpoint_dir("paper")),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
    )
    try:
        wait_until(lambda: len(commands.items) >= 10, 60, "the client's commands")
        process.send_signal(signal.SIGTERM)
        out, err = process.communicate(timeout=20)
    finally:
        if process.poll() is None:
            process.kill()
        sim.stop()
    wait_until(lambda: commands.items[-1][1].source == "shutdown", 5, "the final command")
    commands.close()
    assert process.returncode == 0, err
    last = commands.items[-1][1]
    assert (last.delta, last.v_cmd) == (0.0, 0.0)
    assert "final zero-speed command sent" in err
    assert "grounding failed" in err  # nothing listens on :9, and the client kept driving regardless
