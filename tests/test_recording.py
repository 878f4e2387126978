"""MCAP recordings (services.recording) read back with third-party readers: mcap + mcap-ros2-support,
rosbags."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from services import ros2
from services.contract import (
    CandidateOut,
    Command,
    EpisodeEvent,
    GroundingResult,
    ImageSize,
    PromptsOut,
    TargetOut,
    VehicleState,
)
from services.recording import CHANNELS, Recorder, SceneOutline, scene_outline, topic

VEHICLE = "asv0"
STEPS = 24
DT = 0.1
REFRESH_EVERY = 5
FRAME = (160, 120)  # recorded frame size (the grounding frame is half of it)


def _command(step: int) -> Command:
    return Command(
        vehicle=VEHICLE,
        seq=step,
        delta=round(0.05 * (step % 9) - 0.2, 3),
        v_cmd=round(0.9 - 0.1 * (step % 4), 3),
    )


def _result(step: int) -> GroundingResult:
    x = 20.0 + step
    return GroundingResult(
        description="the magenta floating marker",
        target=TargetOut(box=[x, 30.0, x + 10.0, 40.0], score=0.9, phrase="magenta floating marker"),
        z_t=[1.0, 0.3, 0.5, 0.1, 0.1, 0.01, 0.9, 0.0],
        candidates=[
            CandidateOut(box=[x, 30.0, x + 10.0, 40.0], phrase="magenta floating marker", det_score=0.8),
            CandidateOut(
                box=[5.0, 5.0, 9.0, 12.0], phrase="red buoy", det_score=0.4, rejected_by="attribute"
            ),
        ],
        prompts=PromptsOut(positive=["magenta floating marker"], negative=["red buoy"]),
        timings_ms={"total": 2.0},
        image=ImageSize(width=FRAME[0] // 2, height=FRAME[1] // 2),
        session=VEHICLE,
    )


def _record(path: Path) -> dict[str, list]:
    """A short synthetic episode; returns what was written, by kind."""
    from sim_service.world import build_scene

    scene = build_scene(1, "A", "none", 3)
    written: dict[str, list] = {"commands": [], "times": []}
    with Recorder(path, vehicle=VEHICLE) as recorder:
        recorder.write_scene(0.0, scene)
        recorder.write_event(0.0, EpisodeEvent(vehicle=VEHICLE, event="reset", task=1, layout="A", seed=3))
        for step in range(STEPS):
            t = round(step * DT, 6)
            frame = np.full((FRAME[1], FRAME[0], 3), step * 5, dtype=np.uint8)
            recorder.write_frame(t, frame)
            state = VehicleState(
                vehicle=VEHICLE,
                seq=step,
                stamp_s=t,
                east_m=0.5 * step,
                north_m=0.1 * step,
                heading_rad=0.3,
                surge_mps=1.0,
                sway_mps=0.0,
                yaw_rate_rps=0.01,
                o_env=[0.0] * 20,
                episode_step=step,
            )
            recorder.write_state(t, state)
            if step % REFRESH_EVERY == 0:
                recorder.write_grounding(t, _result(step))
            command = _command(step)
            recorder.write_command(t, command)
            written["commands"].append(command)
            written["times"].append(t)
        recorder.write_event(STEPS * DT, {"event": "done", "outcome": "success", "steps": STEPS})
    written["counts"] = [dict(recorder.counts)]
    return written


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    return path, _record(path)


GROUNDINGS = len(range(0, STEPS, REFRESH_EVERY))
TRAJECTORY_MARKERS = 1 + (STEPS - 1) // 10 + 1  # first state, every 10th, and the final one on close


def _expected_counts() -> dict[str, int]:
    return {
        topic(VEHICLE, "camera"): STEPS,
        topic(VEHICLE, "odom"): STEPS,
        topic(VEHICLE, "cmd_vel"): STEPS,
        topic(VEHICLE, "detections"): GROUNDINGS,
        topic(VEHICLE, "z_t"): GROUNDINGS,
        topic(VEHICLE, "annotations"): GROUNDINGS,
        topic(VEHICLE, "episode"): 2,
        topic(VEHICLE, "scene"): 1,
        topic(VEHICLE, "trajectory"): TRAJECTORY_MARKERS,
    }


def test_read_back_with_mcap_ros2_support(recording) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, written = recording
    counts: Counter[str] = Counter()
    twists, log_times, sizes, annotations, schemas = [], [], [], [], {}
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            counts[channel.topic] += 1
            schemas[channel.topic] = (schema.name, schema.encoding, channel.message_encoding)
            if channel.topic == topic(VEHICLE, "cmd_vel"):
                twists.append((decoded.linear.x, decoded.angular.z))
                log_times.append(message.log_time)
            elif channel.topic == topic(VEHICLE, "camera"):
                assert decoded.format == "jpeg"
                image = cv2.imdecode(np.frombuffer(bytes(decoded.data), np.uint8), cv2.IMREAD_COLOR)
                sizes.append((image.shape[1], image.shape[0]))
            elif channel.topic == topic(VEHICLE, "annotations"):
                annotations.append(decoded)
            elif channel.topic == topic(VEHICLE, "detections"):
                assert decoded.detections[0].id == "target"
                assert decoded.detections[0].results[0].hypothesis.class_id == "magenta floating marker"
    assert dict(counts) == _expected_counts()
    for name, (_, typename) in CHANNELS.items():
        assert schemas[topic(VEHICLE, name)] == (typename, "ros2msg", "cdr")
    assert sizes == [FRAME] * STEPS
    scale = ros2.DEFAULT_TWIST_SCALE
    expected = [
        (
            c.v_cmd * (scale.max_speed_mps if c.v_cmd >= 0 else scale.max_reverse_speed_mps),
            c.delta * scale.max_yaw_rate_rps,
        )
        for c in written["commands"]
    ]
    assert np.allclose(twists, expected, rtol=0, atol=1e-12)
    assert log_times == [round(t * 1e9) for t in written["times"]]  # sim time is the log time
    # Boxes of the 80x60 grounding frame drawn on the 160x120 recorded one (x2); target last, thickest.
    first = annotations[0]
    assert len(first.points) == 3 and first.points[-1].thickness == 3.0
    assert [(p.x, p.y) for p in first.points[-1].points][0] == (40.0, 60.0)
    assert first.texts[-1].text.startswith("z_t chi=1.00")


def test_read_back_with_rosbags(recording) -> None:
    from rosbags.rosbag2.storage_mcap import McapReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    path, written = recording
    reader = McapReader(path)
    reader.open()
    try:
        store = get_typestore(Stores.EMPTY)  # only what the file itself defines
        types: dict = {}
        for connection in reader.connections:
            types.update(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        store.register(types)
        assert {c.topic: c.msgcount for c in reader.connections} == _expected_counts()
        twists, z_ts, odometry = [], [], []
        for connection, timestamp, raw in reader.messages(reader.connections):
            message = store.deserialize_cdr(raw, connection.msgtype)
            if connection.topic == topic(VEHICLE, "cmd_vel"):
                twists.append((timestamp, message.linear.x, message.angular.z))
            elif connection.topic == topic(VEHICLE, "z_t"):
                z_ts.append(message)
            elif connection.topic == topic(VEHICLE, "odom"):
                odometry.append(message.pose.pose.position.x)
            elif connection.topic == topic(VEHICLE, "scene"):
                namespaces = {m.ns for m in message.markers}
                assert {"water", "structures", "objects", "standoff", "start"} <= namespaces
    finally:
        reader.close()
    scale = ros2.DEFAULT_TWIST_SCALE
    commands = written["commands"]
    assert [t for t, _, _ in twists] == [round(t * 1e9) for t in written["times"]]
    for (_, speed, yaw_rate), command in zip(twists, commands, strict=True):
        factor = scale.max_speed_mps if command.v_cmd >= 0 else scale.max_reverse_speed_mps
        assert speed == pytest.approx(command.v_cmd * factor)
        assert yaw_rate == pytest.approx(command.delta * scale.max_yaw_rate_rps)
    assert z_ts[0].layout.dim[0].label == "chi,x,y,w,h,rho,q,eta"
    assert odometry == pytest.approx([0.5 * step for step in range(STEPS)])


def test_a_failed_recording_leaves_no_file(tmp_path) -> None:
    path = tmp_path / "crash.mcap"
    with pytest.raises(RuntimeError, match="boom"):
        with Recorder(path) as recorder:
            recorder.write_frame(0.0, np.zeros((8, 8, 3), np.uint8))
            assert not path.exists()  # written under a temporary name until it closes
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_writing_outside_the_context_is_an_error(tmp_path) -> None:
    recorder = Recorder(tmp_path / "x.mcap")
    with pytest.raises(RuntimeError, match="not open"):
        recorder.write_command(0.0, Command(vehicle=VEHICLE, seq=0, delta=0.0, v_cmd=0.0))
    recorder.open().abort()
    assert list(tmp_path.iterdir()) == []


def test_scene_outline_of_a_simulator_scene() -> None:
    from sim_service.world import build_scene

    scene = build_scene(2, "B", "all", 1)
    outline = scene_outline(scene)
    assert isinstance(outline, SceneOutline)
    assert len(outline.objects) == len(scene.objects) and len(outline.structures) == len(scene.structures)
    assert outline.target_id == scene.target_id and outline.target_standoff
    assert all(0.0 <= c <= 1.0 for obj in outline.objects for c in obj.colour)


@pytest.mark.slow
def test_demo_record_writes_a_recording_mcap_ros2_support_decodes(tmp_path) -> None:
    """The issue's done-when: ``sgnav demo --task 1 --seed 3 --record run.mcap``."""
    import subprocess

    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from tests.conftest import SGNAV_EXE

    path = tmp_path / "run.mcap"
    command = [
        SGNAV_EXE,
        "demo",
        "--task",
        "1",
        "--seed",
        "3",
        "--out",
        str(tmp_path / "demo"),
        "--video",
        "gif",
    ]
    done = subprocess.run([*command, "--record", str(path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    episode = json.loads((tmp_path / "demo" / "episode.json").read_text())
    decoded: dict[str, list] = {}
    with path.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, message in reader.iter_decoded_messages():
            decoded.setdefault(channel.topic, []).append(message)
    camera, commands = decoded[topic(VEHICLE, "camera")], decoded[topic(VEHICLE, "cmd_vel")]
    odometry, detections = decoded[topic(VEHICLE, "odom")], decoded[topic(VEHICLE, "detections")]
    assert len(camera) == len(commands) == episode["steps"] and len(odometry) == episode["steps"] + 1
    image = cv2.imdecode(np.frombuffer(bytes(camera[0].data), np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (480, 640, 3)
    scale = ros2.DEFAULT_TWIST_SCALE
    for twist, step in zip(commands, episode["log"], strict=True):
        delta, v_cmd = (max(-1.0, min(1.0, v)) for v in step["action"])
        assert twist.angular.z == pytest.approx(delta * scale.max_yaw_rate_rps)
        assert twist.linear.x == pytest.approx(
            v_cmd * (scale.max_speed_mps if v_cmd >= 0 else scale.max_reverse_speed_mps)
        )
    final = odometry[-1].pose.pose.position
    assert (final.x, final.y) == pytest.approx(tuple(episode["log"][-1]["pose"][:2]))
    grounded = [d for d in detections if d.detections and d.detections[0].id == "target"]
    assert grounded and "magenta" in grounded[0].detections[0].results[0].hypothesis.class_id
    assert len(decoded[topic(VEHICLE, "z_t")]) == episode["steps"]
    events = [json.loads(m.data) for m in decoded[topic(VEHICLE, "episode")]]
    assert [e["event"] for e in events] == ["reset", "done"] and events[1]["outcome"] == episode["outcome"]
