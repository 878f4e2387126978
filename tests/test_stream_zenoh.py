"""The Zenoh grounding stream with two real peers on 127.0.0.1 (multicast scouting off)."""

from __future__ import annotations

import queue
import threading

import httpx
import pytest

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.settings import ServerConfig, StreamConfig
from grounding_service.stream import GroundingStream
from services.bus import BusConfig, open_session
from services.contract import (
    DescriptionMessage,
    FrameHeader,
    GroundingMessage,
    camera_key,
    decode_message,
    description_key,
    encode_frame,
    encode_message,
    grounding_key,
    grounding_liveliness_key,
)
from tests.conftest import free_port, wait_until
from tests.test_server_support import GatedBackend, harbour_frame, serve, synth_backend

zenoh = pytest.importorskip("zenoh")
DESCRIPTION = "the yellow patrol boat"
WAIT_S = 20.0


def _endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


class Vehicle:
    """An external vehicle on the bus: publishes its camera and description, collects grounding results."""

    def __init__(self, session, vehicle: str) -> None:
        self.session, self.vehicle = session, vehicle
        self.results: queue.Queue[GroundingMessage] = queue.Queue()
        self.camera = session.declare_publisher(
            camera_key(vehicle), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.subscriber = session.declare_subscriber(
            grounding_key(vehicle),
            lambda sample: self.results.put(decode_message(GroundingMessage, sample.payload.to_bytes())),
        )

    def describe(self, description: str) -> None:
        message = DescriptionMessage(vehicle=self.vehicle, description=description)
        self.session.put(description_key(self.vehicle), encode_message(message))

    def send(self, seq: int, target: bool = True, encoding: str = "rgb8") -> None:
        image = harbour_frame(target=target, seed=seq)
        header = FrameHeader(
            vehicle=self.vehicle, seq=seq, stamp_s=0.1 * seq, width=640, height=480, encoding=encoding
        )
        self.camera.put(encode_frame(header, image))

    def first_result(self, seqs: range, target: bool = True) -> GroundingMessage:
        """Stream frames (as a camera does) until a result for one of them comes back."""
        for seq in seqs:
            self.send(seq, target)
            try:
                return self.results.get(timeout=0.25)
            except queue.Empty:
                continue
        raise AssertionError("no grounding result came back")


class Liveliness:
    """Watches the grounding service's liveliness token."""

    def __init__(self, session, instance: str) -> None:
        self.alive, self.gone = threading.Event(), threading.Event()
        self.subscriber = session.liveliness().declare_subscriber(
            grounding_liveliness_key(instance), self._on_sample, history=True
        )

    def _on_sample(self, sample) -> None:
        (self.alive if sample.kind == zenoh.SampleKind.PUT else self.gone).set()


@pytest.fixture(scope="module")
def grounder():
    built = Grounder(GroundingConfig(), backend=synth_backend())
    built.warmup()
    return built


def test_vehicle_gets_grounding_for_its_frame_and_liveliness_follows_the_service(grounder):
    endpoint = _endpoint()
    stream = GroundingStream(StreamConfig(bus=BusConfig(listen=[endpoint]), instance="gtest1"), grounder)
    with open_session(BusConfig(connect=[endpoint], connect_timeout_ms=-1)) as session:
        watcher = Liveliness(session, "gtest1")
        vehicle = Vehicle(session, "asv3")
        with stream:
            assert watcher.alive.wait(WAIT_S), "no liveliness token from the grounding service"
            vehicle.describe(DESCRIPTION)
            message = vehicle.first_result(range(100, 200))
            assert message.vehicle == "asv3" and 100 <= message.frame_seq < 200
            assert message.frame_stamp_s == pytest.approx(0.1 * message.frame_seq)
            assert message.result.description == DESCRIPTION and message.result.session == "asv3"
            assert message.result.z_t[0] == 1.0 and message.result.target is not None
            # The cache age carries across frames of one vehicle, as over HTTP.
            while not vehicle.results.empty():
                vehicle.results.get()
            missed = vehicle.first_result(range(300, 400), target=False)
            assert missed.result.target is None and missed.result.z_t[0] == 1.0 and missed.result.z_t[7] > 0
        assert watcher.gone.wait(WAIT_S), "the liveliness token outlived the stream"
        assert stream.stats.frames_grounded >= 2 and stream.stats.errors == 0


def test_only_the_newest_frame_per_vehicle_is_grounded():
    gated = GatedBackend(synth_backend(), hold_detect=True)
    grounder = Grounder(GroundingConfig(), backend=gated)
    gated.detect_gate.set()
    grounder.warmup()
    gated.detect_gate.clear()
    endpoint = _endpoint()
    config = StreamConfig(bus=BusConfig(listen=[endpoint]), instance="gtest2")
    with GroundingStream(config, grounder) as stream, open_session(BusConfig(connect=[endpoint])) as session:
        watcher = Liveliness(session, "gtest2")
        assert watcher.alive.wait(WAIT_S)
        vehicle = Vehicle(session, "asv4")
        vehicle.describe(DESCRIPTION)
        # The first frames may arrive before the description and be skipped: then the rest drive it.
        vehicle.send(0)
        burst = range(1, 21)
        for seq in burst:
            vehicle.send(seq)
        got_first = gated.detect_entered.acquire(timeout=WAIT_S)  # one frame is inside the model
        assert got_first
        wait_until(lambda: stream.stats.frames_received >= 21, WAIT_S, "the whole burst", poll_s=0.01)
        gated.detect_gate.set()
        seqs = []
        while not seqs or seqs[-1] != 20:
            seqs.append(vehicle.results.get(timeout=WAIT_S).frame_seq)
        # One frame was in the model when the burst came; of the rest only the newest was kept.
        assert len(seqs) <= 2 and seqs[-1] == 20, seqs
        # Every frame is accounted for: grounded, superseded by a newer one, or ahead of the description.
        stats = stream.stats
        assert stats.frames_grounded <= 2 and stats.frames_dropped == 0, stats
        assert stats.frames_grounded + stats.frames_superseded + stats.frames_without_description == 21, stats


def test_bad_frames_are_counted_not_fatal(grounder):
    endpoint = _endpoint()
    config = StreamConfig(bus=BusConfig(listen=[endpoint]), instance="gtest3")
    with GroundingStream(config, grounder) as stream, open_session(BusConfig(connect=[endpoint])) as session:
        watcher = Liveliness(session, "gtest3")
        assert watcher.alive.wait(WAIT_S)
        vehicle = Vehicle(session, "asv5")
        vehicle.describe(DESCRIPTION)
        session.put(camera_key("asv5"), b"not a frame")
        session.put(description_key("asv5"), b'{"vehicle": "asv5"}')
        message = vehicle.first_result(range(10, 100))
        assert message.frame_seq >= 10 and stream.stats.errors >= 1


def test_serve_with_zenoh_shares_sessions_between_http_and_the_bus():
    endpoint = _endpoint()
    config = ServerConfig(
        zenoh=True, stream=StreamConfig(bus=BusConfig(listen=[endpoint]), instance="gtest4")
    )
    with open_session(BusConfig(connect=[endpoint], connect_timeout_ms=-1)) as session:
        watcher = Liveliness(session, "gtest4")
        with serve(config, backend=synth_backend()) as running, httpx.Client(base_url=running.url) as http:
            assert watcher.alive.wait(WAIT_S)
            put = http.put("/sessions/asv6/description", json={"description": DESCRIPTION})
            assert put.status_code == 200
            vehicle = Vehicle(session, "asv6")  # never publishes a description itself
            message = vehicle.first_result(range(0, 100))
            assert message.result.description == DESCRIPTION
            info = http.get("/sessions/asv6").json()
            assert info["frames"] >= 1 and info["description"] == DESCRIPTION
            assert 'sgnav_grounded_frames_total{source="zenoh"}' in http.get("/metrics").text
        assert watcher.gone.wait(WAIT_S), "stopping the server did not close its Zenoh session"
