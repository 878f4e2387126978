"""``sgnav up``: the simulator, the grounding server and the control client as separate processes.

The three processes talk over Zenoh (the simulator peer listens on loopback, the others connect)
and HTTP (the controller posts frames to the grounding server). The supervisor waits for each to be
ready, follows the episode on the bus, and stops everything cleanly, reporting each exit.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import signal
import subprocess
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

from services.errors import ContractError, ServiceUnavailableError
from services.signals import stop_on_signals
from sgnav.loop import ROLES, LoopConfig, loopback_endpoints, process_commands

#: Seconds to wait for a process to become ready (the grounding server loads and warms its models).
READY_TIMEOUT_S = 120.0
#: Seconds a process gets to exit after SIGINT/SIGTERM before it is killed.
STOP_GRACE_S = 10.0
READY_POLL_S = 0.2

log = logging.getLogger("sgnav.up")


@dataclass
class ManagedProcess:
    role: str
    argv: list[str]
    log_path: Path
    process: subprocess.Popen | None = None
    starts: int = 0
    exit_codes: list[int] = field(default_factory=list)

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None


@dataclass
class EpisodeOutcome:
    outcome: str | None
    steps: int
    info: dict


class LoopSupervisor:
    """Starts, watches and stops the loop's processes.

    Args:
        config: the loop configuration (``services/deploy/loop.yaml`` by default).
        log_dir: each process's stdout and stderr go to ``<log_dir>/<role>.log``.
        roles: which roles to run (``sim``, ``grounding``, ``control``).
        executable: the ``sgnav`` executable to run (defaults to the one beside this Python).
    """

    def __init__(
        self,
        config: LoopConfig,
        log_dir: Path,
        roles: tuple[str, ...] = ROLES,
        executable: str | None = None,
    ) -> None:
        import sys

        self.config = config
        self.endpoints = loopback_endpoints(config)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        exe = executable or str(Path(sys.executable).with_name("sgnav"))
        commands = process_commands(config, self.endpoints)
        self.processes = {
            role: ManagedProcess(role, [exe, *commands[role][1:]], self.log_dir / f"{role}.log")
            for role in ROLES
            if role in roles
        }
        self._session = None
        self._bus_stack = contextlib.ExitStack()
        self._episode_done = threading.Event()
        self._outcome: EpisodeOutcome | None = None
        self._subscribers: list = []
        # Bus callbacks only hand payloads over: episode events queue up, of the states only the newest
        # is kept; the supervisor's own thread decodes them (``_receive``).
        self._episode_payloads: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._state_payloads: deque[bytes] = deque(maxlen=1)
        self._last_state_step = 0
        #: Called once the simulator is ready, before the other roles start (``sgnav up --view/--record``).
        self.after_sim_ready = None

    # ------------------------------------------------------------------ processes
    def start(self, role: str) -> None:
        """Start (or restart) one role's process."""
        managed = self.processes[role]
        if managed.running:
            return
        log = open(managed.log_path, "ab")  # noqa: SIM115 - handed to the child, closed on stop
        managed.process = subprocess.Popen(
            managed.argv, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        log.close()
        managed.starts += 1

    def kill(self, role: str) -> int | None:
        """Kill one role's process at once (SIGKILL), as a crash would; returns its exit code."""
        managed = self.processes[role]
        if not managed.running:
            return None
        assert managed.process is not None
        managed.process.kill()
        code = managed.process.wait(timeout=STOP_GRACE_S)
        managed.exit_codes.append(code)
        return code

    def stop(self, role: str) -> int | None:
        """Ask one role's process to stop (SIGINT, then SIGTERM, then SIGKILL)."""
        managed = self.processes[role]
        if managed.process is None or managed.process.poll() is not None:
            if managed.process is not None and managed.process.returncode not in managed.exit_codes[-1:]:
                managed.exit_codes.append(managed.process.returncode)
            return managed.process.returncode if managed.process else None
        for sig in (signal.SIGINT, signal.SIGTERM):
            managed.process.send_signal(sig)
            try:
                code = managed.process.wait(timeout=STOP_GRACE_S)
                managed.exit_codes.append(code)
                return code
            except subprocess.TimeoutExpired:
                continue
        managed.process.kill()
        code = managed.process.wait()
        managed.exit_codes.append(code)
        return code

    def stop_all(self) -> dict[str, int | None]:
        """Stop the controller first (it sends a final zero-speed command), then the servers."""
        codes: dict[str, int | None] = {}
        for role in ("control", "grounding", "sim"):
            if role in self.processes:
                codes[role] = self.stop(role)
        self._close_bus()
        return codes

    # ------------------------------------------------------------------ readiness
    def wait_grounding_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        import httpx

        url = f"{self.endpoints.grounding_url}/readyz"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._check_alive("grounding")
            try:
                if httpx.get(url, timeout=1.0).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(READY_POLL_S)
        raise ServiceUnavailableError(f"grounding server not ready at {url} after {timeout_s:.0f} s")

    def wait_sim_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        from services.contract import sim_liveliness_key

        session = self._bus()
        key = sim_liveliness_key(self.config.vehicle)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._check_alive("sim")
            replies = list(session.liveliness().get(key, timeout=1.0))
            if any(reply.ok is not None for reply in replies):
                return
            time.sleep(READY_POLL_S)
        raise ServiceUnavailableError(f"simulator liveliness token {key} not seen after {timeout_s:.0f} s")

    def _check_alive(self, role: str) -> None:
        managed = self.processes[role]
        if managed.process is not None and managed.process.poll() is not None:
            tail = managed.log_path.read_text(errors="replace").strip().splitlines()[-5:]
            raise ServiceUnavailableError(
                f"{role} exited with code {managed.process.returncode} before it was ready: "
                + " | ".join(tail)
            )

    # ------------------------------------------------------------------ the bus
    def _bus(self):
        if self._session is None:
            from services.bus import BusConfig, open_session
            from services.contract import episode_key, state_key

            bus = BusConfig(mode="peer", connect=[self.endpoints.connect_zenoh], connect_timeout_ms=-1)
            self._session = self._bus_stack.enter_context(open_session(bus))
            episodes, states = self._episode_payloads, self._state_payloads
            self._subscribers = [
                self._session.declare_subscriber(
                    episode_key(self.config.vehicle), lambda sample: episodes.put(sample.payload.to_bytes())
                ),
                self._session.declare_subscriber(
                    state_key(self.config.vehicle), lambda sample: states.append(sample.payload.to_bytes())
                ),
            ]
        return self._session

    def _close_bus(self) -> None:
        if self._session is not None:
            for subscriber in self._subscribers:
                subscriber.undeclare()
            self._subscribers = []
            self._bus_stack.close()  # closes the session
            self._session = None

    def _receive(self, timeout_s: float = 0.0) -> bool:
        """Decode what the bus has delivered, waiting up to ``timeout_s`` for an episode event while
        the episode runs; returns whether the simulator has reported the episode's end."""
        from services.contract import EpisodeEvent, VehicleState, decode_message

        deadline = time.monotonic() + timeout_s
        while not self._episode_done.is_set():
            try:
                payload = self._episode_payloads.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            try:
                event = decode_message(EpisodeEvent, payload)
            except ContractError as error:
                log.warning("up: dropped a bad episode event: %s", error)
                continue
            if event.event == "done":
                self._outcome = EpisodeOutcome(event.outcome, event.step, event.info)
                self._episode_done.set()
        with contextlib.suppress(IndexError):
            payload = self._state_payloads.pop()
            try:
                self._last_state_step = decode_message(VehicleState, payload).episode_step
            except ContractError as error:
                log.warning("up: dropped a bad state message: %s", error)
        return self._episode_done.is_set()

    @property
    def last_state_step(self) -> int:
        """The episode step of the newest vehicle state on the bus."""
        self._receive()
        return self._last_state_step

    @property
    def episode_done(self) -> bool:
        """Whether the simulator has reported the episode's end."""
        return self._receive()

    # ------------------------------------------------------------------ the loop
    def bring_up(self) -> None:
        """Start the simulator, then the grounding server, then the controller, each once ready."""
        if "sim" in self.processes:
            self.start("sim")
            self.wait_sim_ready()
            if self.after_sim_ready is not None:
                self.after_sim_ready()
        else:
            self._bus()
        if "grounding" in self.processes:
            self.start("grounding")
            self.wait_grounding_ready()
        if "control" in self.processes:
            self.start("control")

    def wait_episode(self, timeout_s: float | None = None) -> EpisodeOutcome | None:
        """Block until the simulator reports the episode's end (or a process dies, or timeout)."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._receive(0.2):
            if deadline is not None and time.monotonic() > deadline:
                return None
            sim = self.processes.get("sim")
            if sim is not None and sim.process is not None and sim.process.poll() is not None:
                # The simulator may exit right after publishing "done": give the event a moment.
                self._receive(1.0)
                break
        return self._outcome

    def wait_step(self, step: int, timeout_s: float) -> bool:
        """Block until the vehicle's episode step reaches ``step``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.episode_done or self._last_state_step >= step:
                return True
            time.sleep(0.05)
        return False


def run_up(
    config: LoopConfig,
    log_dir: Path,
    keep_up: bool = False,
    timeout_s: float | None = None,
    view: bool = False,
    view_port: int = 8765,
    record: Path | None = None,
) -> tuple[EpisodeOutcome | None, dict[str, list[int]]]:
    """Run the loop until the episode ends (or, with ``keep_up``, until Ctrl-C/SIGTERM).

    ``view`` serves the loop live to Foxglove on 127.0.0.1:``view_port`` and ``record`` writes it to an
    MCAP file (``sgnav.view.LiveView``, started once the simulator is up).
    Returns the episode outcome (None when kept up or timed out) and each role's exit codes.
    """
    from rich.console import Console

    console = Console(stderr=True)
    roles = ("sim", "grounding") if keep_up else ROLES
    supervisor = LoopSupervisor(config, log_dir, roles=roles)
    stop_requested = threading.Event()
    outcome = None
    relay = _relay(config, supervisor, view, view_port, record) if view or record else None
    if relay is not None:
        supervisor.after_sim_ready = relay.start
    signals = contextlib.ExitStack()
    signals.enter_context(stop_on_signals(stop_requested))
    try:
        with console.status("starting simulator, grounding server and controller..."):
            supervisor.bring_up()
        if keep_up:
            console.print(
                f"[green]up[/]: Zenoh {supervisor.endpoints.connect_zenoh}, grounding "
                f"{supervisor.endpoints.grounding_url}; Ctrl-C stops"
            )
            while not stop_requested.wait(0.5):
                for role in roles:
                    supervisor._check_alive(role)
        else:
            with console.status(f"episode running (task {config.task}, seed {config.seed})..."):
                deadline = None if timeout_s is None else time.monotonic() + timeout_s
                while outcome is None and not stop_requested.is_set():
                    outcome = supervisor.wait_episode(timeout_s=1.0)
                    if outcome is None and supervisor.episode_done:
                        break
                    if deadline is not None and time.monotonic() > deadline:
                        break
                    sim = supervisor.processes["sim"]
                    if sim.process is not None and sim.process.poll() is not None and outcome is None:
                        break
    finally:
        if relay is not None:
            relay.stop()  # after the episode's last messages, before the processes go
        supervisor.stop_all()
        signals.close()
    return outcome, {role: managed.exit_codes for role, managed in supervisor.processes.items()}


def _relay(config: LoopConfig, supervisor: LoopSupervisor, view: bool, port: int, record: Path | None):
    """The loop's live view and/or recorder (``sgnav.view.LiveView``) on the supervisor's bus."""
    from services.bus import BusConfig
    from sgnav.view import LiveView, ViewConfig

    bus = BusConfig(mode="peer", connect=[supervisor.endpoints.connect_zenoh], connect_timeout_ms=-1)
    scene = (config.task, config.layout, config.distractors, config.seed)
    view_config = ViewConfig(
        vehicle=config.vehicle, port=port, bus=bus, serve=view, record=record, scene=scene
    )
    return LiveView(view_config)


def default_log_dir() -> Path:
    return Path(os.getcwd()) / "sgnav-up-logs"
