"""The simulator service on a real Zenoh bus: a test peer and the service on 127.0.0.1 (multicast off)."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from services.bus import BusConfig, open_session
from services.contract import (
    Command,
    EpisodeEvent,
    ResetRequest,
    VehicleState,
    camera_key,
    command_key,
    decode_frame,
    decode_message,
    encode_message,
    episode_key,
    reset_key,
    sim_liveliness_key,
    state_key,
)
from sim_service.env import EnvConfig, HarbourEnv
from sim_service.service import SimService, SimServiceConfig
from sim_service.world import build_scene
from tests.conftest import SGNAV_EXE, free_port

WAIT_S = 20.0  # generous bound for one message on a loaded 2-core machine


class Peer:
    """A test peer: newest-first queues of frames, states and episode events."""

    def __init__(self, session, vehicle: str = "asv0") -> None:  # noqa: ANN001
        self.session = session
        self.vehicle = vehicle
        self.frames: queue.Queue = queue.Queue()
        self.states: queue.Queue = queue.Queue()
        self.episodes: queue.Queue = queue.Queue()

        def into(box: queue.Queue):  # noqa: ANN202 - a zenoh callback that only enqueues
            return lambda sample: box.put(sample.payload.to_bytes())

        self._subs = [
            session.declare_subscriber(camera_key(vehicle), into(self.frames)),
            session.declare_subscriber(state_key(vehicle), into(self.states)),
            session.declare_subscriber(episode_key(vehicle), into(self.episodes)),
        ]
        self.cmd = session.declare_publisher(command_key(vehicle))

    def state(self, seq: int | None = None) -> VehicleState:
        """The next state (with ``seq`` if given; earlier ones are skipped)."""
        while True:
            state = decode_message(VehicleState, self.states.get(timeout=WAIT_S))
            if seq is None or state.seq == seq:
                return state
            assert state.seq < seq, f"state seq {state.seq} overtook the awaited {seq}"

    def frame(self, seq: int) -> np.ndarray:
        while True:
            header, image = decode_frame(self.frames.get(timeout=WAIT_S))
            if header.seq == seq:
                return image

    def episode(self) -> EpisodeEvent:
        return decode_message(EpisodeEvent, self.episodes.get(timeout=WAIT_S))

    def send(self, seq: int, delta: float, v_cmd: float) -> None:
        self.cmd.put(encode_message(Command(vehicle=self.vehicle, seq=seq, delta=delta, v_cmd=v_cmd)))

    def reset(self, **request: object) -> EpisodeEvent:
        payload = encode_message(ResetRequest(**request))
        replies = list(self.session.get(reset_key(self.vehicle), payload=payload))
        assert len(replies) == 1 and replies[0].ok is not None, replies
        return decode_message(EpisodeEvent, replies[0].ok.payload.to_bytes())

    def sim_alive(self) -> bool:
        return bool(list(self.session.liveliness().get(sim_liveliness_key(self.vehicle))))

    def wait_alive(self) -> None:
        """Block until the simulator's liveliness token appears (it is declared once serving)."""
        tokens: queue.Queue = queue.Queue()
        subscriber = self.session.liveliness().declare_subscriber(
            sim_liveliness_key(self.vehicle), lambda sample: tokens.put(sample.kind), history=True
        )
        try:
            import zenoh

            assert tokens.get(timeout=WAIT_S * 3) == zenoh.SampleKind.PUT
        finally:
            subscriber.undeclare()


@contextmanager
def running_service(**overrides: object) -> Iterator[tuple[SimService, Peer]]:
    """The service in a thread, listening on a free port, and a peer connected to it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    fields = {
        "mode": "lockstep",
        "camera_width": 64,
        "camera_height": 48,
        "linger_s": 0.0,
        "bus": BusConfig(listen=[endpoint]),
        "env": EnvConfig(compute_shortest_path=False),
    }
    fields.update(overrides)
    service = SimService(SimServiceConfig(**fields))
    errors: list[BaseException] = []

    def target() -> None:
        try:
            service.run()
        except BaseException as error:  # surfaced in the test below
            errors.append(error)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    assert service.ready.wait(WAIT_S) or errors, "service did not come up"
    try:
        with open_session(BusConfig(connect=[endpoint])) as session:
            yield service, Peer(session)
    finally:
        service.stop()
        thread.join(WAIT_S)
        assert not thread.is_alive(), "service did not stop"
        assert not errors, errors


def test_lockstep_episode_advances_one_step_per_command_and_matches_the_env() -> None:
    with running_service(seed=3, task=2) as (service, peer):
        assert peer.sim_alive()
        event = peer.reset(seed=5)  # a query round trip: from here on the peer sees every message
        assert event.event == "reset" and event.seed == 5 and event.task == 2
        seq = event.info["state_seq"]
        state = peer.state(seq)
        assert state.episode_step == 0 and state.stamp_s == 0.0 and len(state.o_env) == 20
        assert peer.frame(seq).shape == (48, 64, 3)

        local = HarbourEnv(EnvConfig(compute_shortest_path=False))
        local.reset(seed=5, options={"task": 2, "layout": "A", "distractors": "none"})
        assert state.o_env == pytest.approx(local.o_env().tolist(), abs=1e-7)
        actions = [(0.2 * (k % 3 - 1), 0.8) for k in range(6)]
        for k, action in enumerate(actions, start=1):
            peer.send(seq, *action)
            seq += 1
            state = peer.state(seq)
            local.step(np.array(action, np.float32))
            assert state.episode_step == k and state.stamp_s == pytest.approx(0.1 * k)
            assert peer.frame(seq).shape == (48, 64, 3)
            # The published o_env is exactly the environment's observation.
            assert state.o_env == pytest.approx(local.o_env().tolist(), abs=1e-7)
            assert (state.east_m, state.north_m) == pytest.approx(local.dynamics.state.pose[:2])
        assert state.surge_mps > 0.5


def test_bad_commands_are_ignored_counted_and_the_service_keeps_running() -> None:
    with running_service() as (service, peer):
        seq = peer.reset(seed=1).info["state_seq"]
        peer.state(seq)
        peer.cmd.put(b"not json")
        peer.cmd.put(b'{"vehicle": "asv0", "seq": %d, "delta": 5.0, "v_cmd": 0.0}' % seq)
        peer.cmd.put(b'{"vehicle": "asv0", "seq": %d, "delta": NaN, "v_cmd": 0.0}' % seq)
        peer.cmd.put(encode_message(Command(vehicle="asv9", seq=seq, delta=0.0, v_cmd=1.0)))
        peer.send(seq + 7, 0.0, 1.0)  # answers a state that was never published
        peer.send(seq, 0.0, 1.0)  # the one valid command
        state = peer.state()
        assert state.seq == seq + 1 and state.episode_step == 1  # exactly one step
        assert service.stats.invalid_commands == 4
        assert service.stats.out_of_sequence_commands == 1
        assert service.stats.commands == 6 and service.stats.steps == 1
        replies = list(peer.session.get(reset_key("asv0"), payload=b'{"task": 9}'))
        assert replies[0].err is not None and b"task" in replies[0].err.payload.to_bytes()
        peer.send(seq + 1, 0.0, 1.0)
        assert peer.state().seq == seq + 2  # still serving


def test_randomised_protocol_episodes_report_their_placements() -> None:
    env = EnvConfig(compute_shortest_path=False, max_episode_steps=2)
    with running_service(seed=5, episodes=1, env=env, protocol="randomised", layout="B") as (service, peer):
        reset = peer.reset(seed=5)
        assert reset.info["protocol"] == "randomised"
        seq = reset.info["state_seq"]
        assert peer.episode().event == "reset"
        for _ in range(2):
            peer.send(seq, 0.0, 0.5)
            seq += 1
        done = peer.episode()
        assert done.event == "done" and done.info["protocol"] == "randomised"
        scene = build_scene(1, "B", "none", 5, protocol="randomised")
        assert done.info["placements"] == scene.placements()
        assert done.info["start_pose"] == pytest.approx(list(scene.start_pose), abs=1e-3)
    assert service.stats.episodes == 1


def test_episode_end_event_then_next_episode_and_stop_after_n() -> None:
    env = EnvConfig(compute_shortest_path=False, max_episode_steps=4)
    with running_service(seed=10, episodes=2, env=env, encoding="jpeg") as (service, peer):
        seq = peer.reset(seed=10).info["state_seq"]
        assert peer.frame(seq).shape == (48, 64, 3)  # a JPEG frame decodes to the header's size
        assert peer.episode().event == "reset"
        for _ in range(4):
            peer.send(seq, 0.0, 0.5)
            seq += 1
        done = peer.episode()
        assert done.event == "done" and done.outcome == "timeout" and done.step == 4
        assert done.info["steps"] == 4 and done.info["path_length_m"] > 0
        assert done.info["protocol"] == "paper" and len(done.info["start_pose"]) == 3
        assert "large_green_buoy" in done.info["placements"]
        assert peer.state(seq).done
        nxt = peer.episode()
        assert nxt.event == "reset" and nxt.seed == 11
        seq = nxt.info["state_seq"]
        for _ in range(4):
            peer.send(seq, 0.0, 0.5)
            seq += 1
        assert peer.episode().outcome == "timeout"
    assert service.stats.episodes == 2


def test_realtime_holds_the_latest_command_and_stops_when_it_goes_stale() -> None:
    with running_service(mode="realtime", rate_hz=20.0, stale_command_s=0.3) as (_, peer):
        first = peer.state()
        assert first.surge_mps == 0.0
        surge = 0.0
        for _ in range(200):  # keep commanding full ahead until the hull is under way
            peer.send(0, 0.0, 1.0)
            surge = peer.state().surge_mps
            if surge > 1.0:
                break
        assert surge > 1.0
        # No more commands: after 0.3 s the service commands zero and the hull slows down.
        speeds = [peer.state().surge_mps for _ in range(30)]
        assert speeds[-1] < 0.6 * max(speeds)


def test_config_file_with_flags_on_top(tmp_path) -> None:  # noqa: ANN001
    from services.errors import ConfigError
    from sim_service.service_cli import build_config

    path = tmp_path / "sim.yaml"
    path.write_text("task: 3\nseed: 4\nmode: lockstep\nbus: {listen: ['tcp/127.0.0.1:7999']}\n")
    cfg = build_config(path, {"seed": 9, "connect": ["tcp/127.0.0.1:7000"], "listen": None})
    assert (cfg.task, cfg.seed, cfg.mode) == (3, 9, "lockstep")
    assert cfg.bus.listen == ["tcp/127.0.0.1:7999"] and cfg.bus.connect == ["tcp/127.0.0.1:7000"]
    path.write_text("rate_hz: -1\n")
    with pytest.raises(ConfigError, match="rate_hz"):
        build_config(path, {})
    with pytest.raises(ConfigError, match="layout 'Z'"):
        SimService(SimServiceConfig(layout="Z"))


@pytest.mark.parametrize(("flags", "field"), [(["--task", "7"], "task"), (["--layout", "Z"], "layout")])
def test_cli_rejects_bad_flags_in_one_line(flags: list[str], field: str) -> None:
    bad = subprocess.run([SGNAV_EXE, "sim", "run", *flags], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and field in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_cli_runs_until_sigterm() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [
            SGNAV_EXE,
            "sim",
            "run",
            "--mode",
            "lockstep",
            "--camera-width",
            "64",
            "--camera-height",
            "48",
            "--listen",
            endpoint,
            "--seed",
            "2",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with open_session(BusConfig(connect=[endpoint], connect_timeout_ms=60000)) as session:
            peer = Peer(session)
            peer.wait_alive()
            seq = peer.reset(seed=2).info["state_seq"]
            peer.send(seq, 0.0, 1.0)
            assert peer.state(seq + 1).episode_step == 1
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    assert process.returncode == 0, stderr[-2000:]
    assert "1 steps" in stderr


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
