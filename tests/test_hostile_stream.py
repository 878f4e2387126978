"""Hostile traffic on the Zenoh bus against the grounding stream (real peers on 127.0.0.1).

The JPEG bomb, garbage and exceptions from inside the backend never stop grounding; a dead worker is
restarted and a stuck one replaced, with the liveliness token withdrawn (and ``/readyz`` 503) until a worker
beats again, or for as long as none can; a flood of vehicle ids cannot starve a real vehicle; what the
stream remembers per vehicle is bounded like the sessions; the message codecs only ever raise
``ContractError`` (property-based, bounded).
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time

import cv2
import httpx
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.sessions import GroundingSessions
from grounding_service.server.settings import ServerConfig, StreamConfig
from grounding_service.stream import FrameScheduler, GroundingStream
from services.bus import BusConfig, open_session
from services.contract import (
    Command,
    DescriptionMessage,
    EpisodeEvent,
    FrameHeader,
    GroundingMessage,
    ResetRequest,
    VehicleState,
    camera_key,
    decode_message,
    description_key,
    encode_frame,
    encode_message,
    grounding_key,
    grounding_liveliness_key,
)
from services.errors import ContractError
from tests.conftest import free_port, wait_until
from tests.test_hostile_images import jpeg_bomb
from tests.test_server_support import GatedBackend, harbour_frame, png_bomb, serve, synth_backend

zenoh = pytest.importorskip("zenoh")
DESCRIPTION = "the yellow patrol boat"
WAIT_S = 20.0
FUZZ = settings(max_examples=150, deadline=None, database=None, suppress_health_check=list(HealthCheck))


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


class Sabotaged:
    """A real backend that raises the planned exceptions on its next ``detect`` calls (then works)."""

    def __init__(self, inner: object) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "lite")
        self.plan: list[BaseException] = []

    def warmup(self) -> None:
        self.inner.warmup()

    def detect(self, image, positive, negative):
        if self.plan:
            raise self.plan.pop(0)
        return self.inner.detect(image, positive, negative)

    def verify(self, image, boxes, prompts):
        return self.inner.verify(image, boxes, prompts)

    def embed_text(self, texts):
        return self.inner.embed_text(texts)


class WorkerKiller(BaseException):
    """Not an ``Exception``: nothing per frame catches it, so it ends the worker thread (a stand-in for
    whatever could)."""


class Token:
    """Every PUT/DELETE of a grounding liveliness token, in order."""

    def __init__(self, session, instance: str) -> None:
        self.kinds: list[str] = []
        self._lock = threading.Lock()
        self.subscriber = session.liveliness().declare_subscriber(
            grounding_liveliness_key(instance), self._on_sample, history=True
        )

    def _on_sample(self, sample) -> None:
        with self._lock:
            self.kinds.append("put" if sample.kind == zenoh.SampleKind.PUT else "delete")

    def seen(self, *kinds: str) -> bool:
        with self._lock:
            history = list(self.kinds)
        position = 0
        for kind in history:
            if position < len(kinds) and kind == kinds[position]:
                position += 1
        return position == len(kinds)

    @property
    def alive(self) -> bool:
        with self._lock:
            return bool(self.kinds) and self.kinds[-1] == "put"


class Vehicle:
    """An external vehicle: publishes small camera frames and its description, collects its results."""

    def __init__(self, session, vehicle: str, size: tuple[int, int] = (320, 240)) -> None:
        self.session, self.vehicle, self.size = session, vehicle, size
        self.results: queue.Queue[GroundingMessage] = queue.Queue()
        self.subscriber = session.declare_subscriber(
            grounding_key(vehicle),
            lambda sample: self.results.put(decode_message(GroundingMessage, sample.payload.to_bytes())),
        )

    def describe(self, description: str = DESCRIPTION) -> None:
        message = DescriptionMessage(vehicle=self.vehicle, description=description)
        self.session.put(description_key(self.vehicle), encode_message(message))

    def frame(self, seq: int, encoding: str = "rgb8") -> bytes:
        width, height = self.size
        header = FrameHeader(
            vehicle=self.vehicle, seq=seq, stamp_s=0.1 * seq, width=width, height=height, encoding=encoding
        )
        return encode_frame(header, harbour_frame(width, height, seed=seq))

    def send(self, seq: int, encoding: str = "rgb8") -> None:
        self.session.put(camera_key(self.vehicle), self.frame(seq, encoding))

    def result_for(self, seqs: range, timeout_s: float = 0.3) -> GroundingMessage:
        """Stream frames until a result for one of them comes back."""
        for seq in seqs:
            self.send(seq)
            try:
                while True:
                    message = self.results.get(timeout=timeout_s)
                    if message.frame_seq >= seqs.start:
                        return message
            except queue.Empty:
                continue
        raise AssertionError(f"no grounding result for vehicle {self.vehicle}")


@pytest.fixture
def grounder():
    built = Grounder(GroundingConfig(), backend=synth_backend())
    built.warmup()
    return built


@contextlib.contextmanager
def bus_and_stream(grounder, instance: str, **stream_options):
    where = endpoint()
    config = StreamConfig(bus=BusConfig(listen=[where]), instance=instance, heartbeat_s=0.1, **stream_options)
    with GroundingStream(config, grounder) as stream, open_session(BusConfig(connect=[where])) as session:
        token = Token(session, instance)
        wait_until(lambda: token.alive, WAIT_S, "the grounding stream's liveliness token")
        yield stream, session, token


# --------------------------------------------------------------------------- hostile frames
def test_after_a_jpeg_bomb_and_garbage_the_stream_grounds_the_next_valid_frame(grounder, caplog):
    caplog.set_level(logging.WARNING, logger="sgnav.stream")
    with bus_and_stream(grounder, "hostile1") as (stream, session, token):
        vehicle = Vehicle(session, "asv1")
        vehicle.describe()
        assert vehicle.result_for(range(0, 50)).vehicle == "asv1"
        bomb = FrameHeader(vehicle="asv1", seq=1, stamp_s=0.0, width=16, height=16, encoding="jpeg")
        head = bomb.model_dump_json().encode()
        hostile = [
            b"SGF1" + len(head).to_bytes(4, "little") + head + jpeg_bomb(),  # the 750-byte frame of the probe
            b"SGF1" + len(head).to_bytes(4, "little") + head + png_bomb(20000, 20000),
            b"SGF1" + (2**32 - 1).to_bytes(4, "little"),
            b"not a frame at all",
            b"SGF1" + len(head).to_bytes(4, "little") + head + b"\xff\xd8\xff" + b"\x00" * 600,
            vehicle.frame(9, "jpeg")[:-200],  # a truncated JPEG frame
            Vehicle(session, "intruder").frame(3),  # a frame naming another vehicle
        ]
        caplog.clear()
        errors_before = stream.stats.errors
        for payload in hostile:
            session.put(camera_key("asv1"), payload)
            time.sleep(0.05)  # one at a time: each is grounded, not superseded by the next
        wait_until(
            lambda: stream.stats.errors >= errors_before + len(hostile), WAIT_S, "every hostile frame refused"
        )
        assert vehicle.result_for(range(100, 150)).frame_seq >= 100
        assert stream.health_problem() is None and token.kinds == ["put"]
        refusals = [r for r in caplog.records if r.name == "sgnav.stream"]
        assert len(refusals) == 1 and "65500x65500" in refusals[0].getMessage()  # rate-limited: one line
        assert all(r.levelno == logging.WARNING for r in refusals)


def test_exceptions_from_inside_the_backend_cost_one_frame_not_the_worker():
    backend = Sabotaged(synth_backend())
    grounder = Grounder(GroundingConfig(), backend=backend)
    grounder.warmup()
    with bus_and_stream(grounder, "hostile2") as (stream, session, token):
        vehicle = Vehicle(session, "asv2")
        vehicle.describe()
        assert vehicle.result_for(range(0, 50))
        backend.plan = [
            cv2.error("OpenCV(4.x) error: (-215:Assertion failed)"),
            MemoryError(),
            RuntimeError("boom"),
        ]
        message = vehicle.result_for(range(100, 200))
        assert not backend.plan and message.frame_seq >= 100
        assert stream.stats.errors >= 3 and stream.stats.worker_restarts == 0 and token.kinds == ["put"]


def test_a_dead_worker_is_restarted_and_the_token_withdrawn_until_it_is(monkeypatch):
    monkeypatch.setattr(threading, "excepthook", lambda args: None)  # the kill is on purpose
    backend = Sabotaged(synth_backend())
    grounder = Grounder(GroundingConfig(), backend=backend)
    grounder.warmup()
    with bus_and_stream(grounder, "hostile3", workers=2) as (stream, session, token):
        vehicle = Vehicle(session, "asv3")
        vehicle.describe()
        assert vehicle.result_for(range(0, 50))
        backend.plan = [WorkerKiller(), WorkerKiller()]  # both workers, one after the other
        seqs = iter(range(50, 10_000))

        def killed() -> bool:
            vehicle.send(next(seqs))
            return not backend.plan and stream.stats.worker_restarts >= 2

        wait_until(killed, WAIT_S, "both workers killed and restarted", poll_s=0.05)
        wait_until(
            lambda: token.seen("put", "delete", "put"), WAIT_S, "the token withdrawn, then declared again"
        )
        assert vehicle.result_for(range(100, 200)).frame_seq >= 100
        assert stream.health_problem() is None


def _send_until_detect_entered(vehicle, gated) -> bool:
    """Send the vehicle's frames until a worker enters the gated model: on a loaded machine a single
    frame sent right after the description need not reach a worker."""
    deadline = time.monotonic() + WAIT_S
    seq = 0
    while time.monotonic() < deadline:
        vehicle.send(seq)
        seq += 1
        if gated.detect_entered.acquire(timeout=0.5):
            return True
    return False


def test_a_stuck_backend_withdraws_the_token_and_fails_readyz_for_as_long_as_no_worker_can_ground():
    gated = GatedBackend(synth_backend(), hold_detect=True)
    where = endpoint()
    stream = StreamConfig(
        bus=BusConfig(listen=[where]), instance="hostile4", heartbeat_s=0.1, stuck_after_s=0.5
    )
    config = ServerConfig(zenoh=True, stream=stream)
    with open_session(BusConfig(connect=[where], connect_timeout_ms=-1)) as session:
        token = Token(session, "hostile4")
        gated.detect_gate.set()  # warm-up passes
        with serve(config, backend=gated) as running, httpx.Client(base_url=running.url) as http:
            wait_until(lambda: token.alive, WAIT_S, "the liveliness token")
            assert http.get("/readyz").status_code == 200
            gated.detect_gate.clear()
            first, second = Vehicle(session, "asv4"), Vehicle(session, "asv5")
            for vehicle in (first, second):
                vehicle.describe()
            assert _send_until_detect_entered(first, gated)  # worker 1 is stuck in the model
            wait_until(lambda: running.service.stream.stats.worker_restarts == 1, WAIT_S, "worker 1 replaced")
            assert _send_until_detect_entered(second, gated)  # and its replacement too: none left
            wait_until(lambda: token.seen("put", "delete") and not token.alive, WAIT_S, "the token withdrawn")
            time.sleep(1.0)
            ready = http.get("/readyz")
            assert ready.status_code == 503 and ready.json()["error"]["code"] == "stream_unhealthy", (
                ready.text
            )
            assert not token.alive and running.service.stream.stats.worker_restarts == 1
            gated.detect_gate.set()  # the backend comes back
            wait_until(lambda: token.alive, WAIT_S, "the token declared again")
            wait_until(lambda: http.get("/readyz").status_code == 200, WAIT_S, "/readyz 200 again")
            assert first.result_for(range(10, 60)).frame_seq >= 10


# --------------------------------------------------------------------------- floods and bounded state
def test_a_flood_of_vehicle_ids_cannot_starve_a_real_vehicle(grounder):
    with bus_and_stream(grounder, "hostile5", max_pending_vehicles=32) as (stream, session, token):
        real = Vehicle(session, "real", (160, 120))
        real.describe()
        assert real.result_for(range(0, 50))
        image = harbour_frame(160, 120)
        stop = threading.Event()

        def flood() -> None:
            with open_session(BusConfig(connect=list(stream.config.bus.listen))) as attacker:
                for index in range(6000):
                    if stop.is_set():
                        return
                    name = f"flood{index}"
                    if index % 3 == 0:  # a third of them even have a description
                        message = DescriptionMessage(vehicle=name, description=f"the red buoy number {index}")
                        attacker.put(description_key(name), encode_message(message))
                    header = FrameHeader(vehicle=name, seq=index, stamp_s=0.0, width=160, height=120)
                    attacker.put(camera_key(name), encode_frame(header, image))
                time.sleep(0.5)

        attacker = threading.Thread(target=flood)
        attacker.start()
        gaps, last, seq = [], time.monotonic(), 1000
        try:
            while attacker.is_alive():
                real.send(seq)
                seq += 1
                with contextlib.suppress(queue.Empty):
                    real.results.get(timeout=0.05)
                    now = time.monotonic()
                    gaps.append(now - last)
                    last = now
                assert len(stream._scheduler) <= 32
        finally:
            stop.set()
            attacker.join()
        assert gaps and max(gaps) < 2.0, f"the real vehicle waited {max(gaps):.1f} s between results"
        assert stream.stats.frames_dropped > 0 and stream.stats.frames_received > 1000
        assert stream.stats.errors == 0  # every flood frame was valid: grounded or dropped, none refused
        assert len(stream._vehicles) <= stream.sessions.max_sessions and stream.health_problem() is None


def test_an_evicted_vehicle_is_forgotten_description_included():
    built = Grounder(GroundingConfig(), backend=synth_backend())
    sessions = GroundingSessions(built, ttl_s=600, max_sessions=2)
    where = endpoint()
    config = StreamConfig(bus=BusConfig(listen=[where]), instance="hostile6", heartbeat_s=0.1)
    with (
        GroundingStream(config, built, sessions=sessions) as stream,
        open_session(BusConfig(connect=[where])) as bus,
    ):
        old = Vehicle(bus, "old")
        old.describe()
        assert old.result_for(range(0, 50))
        assert "old" in stream._vehicles
        for name in ("new1", "new2"):
            Vehicle(bus, name).describe()
        wait_until(lambda: sessions.info("old") is None, WAIT_S, "the old vehicle evicted")
        stream.sweep()
        assert "old" not in stream._vehicles
        before = stream.stats.frames_without_description
        for seq in range(100, 110):
            old.send(seq)
        wait_until(
            lambda: stream.stats.frames_without_description > before, WAIT_S, "frames without description"
        )
        with contextlib.suppress(queue.Empty):
            while True:
                assert old.results.get(timeout=0.3).frame_seq < 100, "grounded with its forgotten description"


def test_the_scheduler_keeps_the_newest_frame_round_robin_and_stays_bounded():
    scheduler = FrameScheduler(capacity=3)
    assert scheduler.offer("a", "ka", b"a1", established=True) == "queued"
    assert scheduler.offer("b", "kb", b"b1", established=False) == "queued"
    assert scheduler.offer("a", "ka", b"a2", established=True) == "superseded"  # keeps its turn
    assert scheduler.offer("c", "kc", b"c1", established=False) == "queued"
    assert scheduler.offer("d", "kd", b"d1", established=False) == "dropped"  # full: a newcomer waits outside
    assert scheduler.offer("e", "ke", b"e1", established=True) == "displaced"  # b (never grounded) goes
    assert len(scheduler) == 3
    assert scheduler.take() == ("a", "ka", b"a2")
    assert scheduler.offer("a", "ka", b"a3", established=True) == "queued"  # back of the queue
    assert scheduler.take() == ("c", "kc", b"c1")
    assert scheduler.take() == ("e", "ke", b"e1")
    assert scheduler.take() is None  # a is still busy: one frame per vehicle at a time
    scheduler.done("a")
    assert scheduler.take() == ("a", "ka", b"a3")


def test_the_simulator_drops_a_command_flood_instead_of_queueing_it():
    from sim_service.service import MAX_PENDING_EVENTS, SimService, SimServiceConfig

    service = SimService(SimServiceConfig())
    for _ in range(MAX_PENDING_EVENTS + 500):
        service._enqueue("command", b"{}")
    assert service._events.qsize() == MAX_PENDING_EVENTS and service.stats.dropped_events == 500
    assert service._parse_command(b"x" * 100_000) is None and service.stats.invalid_commands == 1


# --------------------------------------------------------------------------- message codecs, fuzzed
MESSAGES = (
    DescriptionMessage,
    Command,
    VehicleState,
    EpisodeEvent,
    ResetRequest,
    GroundingMessage,
    FrameHeader,
)
JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=30),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=12), inner, max_size=5),
    max_leaves=15,
)


@FUZZ
@given(model=st.sampled_from(MESSAGES), raw=st.binary(max_size=200))
def test_message_codecs_only_raise_contract_errors_on_any_bytes(model, raw):
    with contextlib.suppress(ContractError):
        decode_message(model, raw)


@FUZZ
@given(
    model=st.sampled_from(MESSAGES),
    fields=st.dictionaries(
        st.sampled_from(["vehicle", "seq", "stamp_s", "description", "delta", "v_cmd", "event", "x"]), JSON
    ),
)
def test_message_codecs_only_raise_contract_errors_on_any_json(model, fields):
    import json

    with contextlib.suppress(ContractError):
        message = decode_message(model, json.dumps(fields))
        assert decode_message(model, encode_message(message)) == message  # what decodes, round-trips


def test_message_codecs_refuse_the_probes_json():
    for raw in (
        b"[" * 100_000 + b"]" * 100_000,
        b'{"vehicle": "a", "description": ' + b"9" * 5000 + b"}",
        b'{"vehicle": "a", "description": "\\ud800"}',
        b'{"vehicle": "a", "description": "\xed\xa0\x80"}',
    ):
        with pytest.raises(ContractError):
            decode_message(DescriptionMessage, raw)
    assert np.isfinite(decode_message(Command, b'{"vehicle":"a","seq":0,"delta":1,"v_cmd":-1}').delta)
