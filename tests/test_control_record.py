"""``sgnav control run --record``: the control client against a real simulator service and real Zenoh
peers, its recording read back with mcap + mcap-ros2-support (commands equal those on the bus, frames,
odometry, the grounding results' boxes, episode events, sim time as log time)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections import defaultdict
from concurrent.futures import Future
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from services import ros2
from services.contract import CandidateOut, GroundingResult, ImageSize, PromptsOut, TargetOut
from services.recording import topic
from tests.conftest import free_port, wait_until
from tests.test_control_client import DESCRIPTION, Commands, Sim, _client

VEHICLE = "asv0"
STEPS = 23
REFRESH_EVERY = 5


class FixedGrounding:
    """A grounding link answering every frame at once with a target box that moves with the call count."""

    name = "fixed"

    def __init__(self) -> None:
        self.results: list[GroundingResult] = []
        self.lock = threading.Lock()

    def submit(self, image: np.ndarray, description: str, session: str) -> Future[GroundingResult]:
        with self.lock:
            x = 40.0 + 3 * len(self.results)
            result = GroundingResult(
                description=description,
                target=TargetOut(box=[x, 50.0, x + 20.0, 70.0], score=0.8, phrase="magenta target point"),
                z_t=[1.0, 0.1, 0.4, 0.08, 0.1, 0.01, 0.8, 0.0],
                candidates=[
                    CandidateOut(box=[x, 50.0, x + 20.0, 70.0], phrase="magenta target point", det_score=0.7),
                    CandidateOut(
                        box=[5.0, 6.0, 15.0, 20.0], phrase="buoy", det_score=0.3, rejected_by="colour"
                    ),
                ],
                prompts=PromptsOut(positive=["magenta target point"], negative=[]),
                timings_ms={"total": 1.0},
                image=ImageSize(width=image.shape[1], height=image.shape[0]),
                session=session,
            )
            self.results.append(result)
        future: Future[GroundingResult] = Future()
        future.set_result(result)
        return future

    def reset_session(self, session: str) -> None:
        return None

    def close(self) -> None:
        pass


def _read(path: Path) -> dict[str, list[tuple[int, Any]]]:
    """topic -> [(log time ns, decoded message)] in log-time order, decoded by mcap-ros2-support."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    decoded: dict[str, list[tuple[int, Any]]] = defaultdict(list)
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for _, channel, message, ros_msg in reader.iter_decoded_messages(log_time_order=False):
            decoded[channel.topic].append((message.log_time, ros_msg))
    return decoded


def _twist(command: Any) -> tuple[float, float]:
    scale = ros2.DEFAULT_TWIST_SCALE
    speed = scale.max_speed_mps if command.v_cmd >= 0 else scale.max_reverse_speed_mps
    return command.v_cmd * speed, command.delta * scale.max_yaw_rate_rps


def _sent(commands: Commands) -> list[Any]:
    """The commands on the bus, a lockstep re-send of the same command counted once."""
    sent: list[Any] = []
    for _, command in commands.items:
        if not sent or command != sent[-1]:
            sent.append(command)
    return sent


@pytest.fixture(scope="module")
def policy() -> Any:
    from control_client.policies import load_policy

    return load_policy("sgnav", 0)


def test_lockstep_run_records_what_the_client_received_and_sent(policy: Any, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "control.mcap"
    sim = Sim(endpoint, "lockstep")
    commands = Commands(endpoint)
    link = FixedGrounding()
    client = _client(
        endpoint, policy, lockstep=True, max_steps=STEPS, refresh_every=REFRESH_EVERY, link=link, record=path
    )
    try:
        client.run()
        wait_until(lambda: len(commands.items) >= STEPS + 1, 5, "the final command")
    finally:
        sim.stop()
        commands.close()
    assert path.is_file() and not [p for p in tmp_path.iterdir() if p != path]  # no temporary left behind
    decoded = _read(path)

    # Every command the client published, in order, as Twist in physical units.
    sent = _sent(commands)
    assert sent[-1].source == "shutdown" and sum(c.source == "policy" for c in sent) == STEPS
    twists = [(m.linear.x, m.angular.z) for _, m in decoded[topic(VEHICLE, "cmd_vel")]]
    assert np.allclose(twists, [_twist(c) for c in sent], rtol=0, atol=1e-12)

    # Sim time is the log time: a command is logged at the stamp of the state it answers.
    odometry = decoded[topic(VEHICLE, "odom")]
    stamps = [ros2.from_time(m.header.stamp) for _, m in odometry]
    assert [t for t, _ in odometry] == [round(s * 1e9) for s in stamps]
    assert {t for t, _ in decoded[topic(VEHICLE, "cmd_vel")]} <= {t for t, _ in odometry}
    assert len(odometry) >= STEPS

    # The frames it received, as JPEG CompressedImage of the simulator's camera size.
    camera = decoded[topic(VEHICLE, "camera")]
    assert len(camera) >= STEPS // REFRESH_EVERY
    assert all(m.format == "jpeg" for _, m in camera)
    image = cv2.imdecode(np.frombuffer(bytes(camera[-1][1].data), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)

    # The grounding results with their boxes (target, then candidates), drawn on the camera image.
    # Every 5th step of the episode; a restart the client asks for after a stall (a loaded machine)
    # runs the episode from step 0 again, which adds at most one refresh.
    refreshes = len(range(0, STEPS, REFRESH_EVERY))
    assert client.stats["grounded"] == len(link.results)
    assert refreshes <= len(link.results) <= refreshes + client.stats["episode_restarts"]
    detections = [m for _, m in decoded[topic(VEHICLE, "detections")]]
    assert len(detections) == len(link.results)
    for message, result in zip(detections, link.results, strict=True):
        target = message.detections[0]
        assert target.id == "target"
        assert target.results[0].hypothesis.class_id == "magenta target point"
        x1, y1, x2, y2 = result.target.box
        assert (target.bbox.center.position.x, target.bbox.size_x) == pytest.approx(((x1 + x2) / 2, x2 - x1))
        assert [d.id for d in message.detections[1:]] == ["candidate:0:kept", "candidate:1:colour"]
    annotations = [m for _, m in decoded[topic(VEHICLE, "annotations")]]
    assert len(annotations) == len(link.results)
    scale_x = 640 / link.results[0].image.width
    first_box = annotations[0].points[-1]
    assert first_box.thickness == 3.0 and first_box.points[0].x == pytest.approx(40.0 * scale_x)

    # z_t: each result's, and the aged one the policy acted on in between (one per policy command).
    z_ts = [m for _, m in decoded[topic(VEHICLE, "z_t")]]
    assert len(z_ts) == STEPS and z_ts[0].layout.dim[0].label == "chi,x,y,w,h,rho,q,eta"

    # Episode events the client heard (the simulator's reset on the client's restart request).
    events = [json.loads(m.data) for _, m in decoded[topic(VEHICLE, "episode")]]
    assert events and events[0]["event"] == "reset" and events[0]["task"] == 1
    assert client.stats["recorded"]["cmd_vel"] == len(sent)


def test_control_run_cli_record_option(tmp_path: Path) -> None:
    """``sgnav control run --record`` as a process: the file appears once it stops, commands as sent."""
    from control_client.policies import shipped_checkpoint_dir

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "cli.mcap"
    sim = Sim(endpoint, "lockstep")
    commands = Commands(endpoint)
    try:
        done = subprocess.run(
            [
                sys.executable,
                "-m",
                "sgnav.cli",
                "control",
                "run",
                "--description",
                DESCRIPTION,
                "--lockstep",
                "--max-steps",
                "12",
                "--grounding",
                "http://127.0.0.1:9",  # nothing there: grounding fails, the client drives on
                "--grounding-timeout-s",
                "0.2",
                "--connect",
                endpoint,
                "--checkpoint-dir",
                str(shipped_checkpoint_dir("paper")),
                "--record",
                str(path),
            ],
            capture_output=True,
            text=True,
            timeout=120,
            env={**os.environ, "COLUMNS": "200"},
        )
        assert done.returncode == 0, done.stderr[-3000:]
        wait_until(
            lambda: commands.items and commands.items[-1][1].source == "shutdown", 5, "the last command"
        )
    finally:
        sim.stop()
        commands.close()
    decoded = _read(path)
    sent = _sent(commands)
    twists = [(m.linear.x, m.angular.z) for _, m in decoded[topic(VEHICLE, "cmd_vel")]]
    assert len(twists) == len(sent) == 13
    assert np.allclose(twists, [_twist(c) for c in sent], rtol=0, atol=1e-12)
    assert decoded[topic(VEHICLE, "odom")] and decoded[topic(VEHICLE, "camera")]
    assert topic(VEHICLE, "detections") not in decoded  # no grounding answered
    assert "recorded" in done.stderr
