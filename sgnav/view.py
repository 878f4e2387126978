"""``sgnav view``: a running loop, live in Foxglove.

Subscribes to one vehicle's keys on the Zenoh bus (camera, state, cmd_vel, grounding target and
episode, :mod:`services.contract`) and relays them to a Foxglove WebSocket server (foxglove-sdk) as
the ROS 2 messages of a recording (:mod:`services.recording`: same topics, ``ros2msg`` schemas, CDR).
With ``record``, the same messages also go to an MCAP recording (:class:`services.recording.Recorder`,
the messages' sim time as log time); ``serve=False`` records without a server (``sgnav up --record``).
On an episode reset the harbour is rebuilt from the event's task, layout, distractors and seed and
sent as the ``scene`` markers, again every :data:`SCENE_REPEAT_S` so that a client connecting later
sees the map too. Bus callbacks only enqueue (camera: the newest frame only); decoding and sending
happen on one worker thread. The server binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from services import ros2
from services.bus import DEFAULT_ENDPOINT, BusConfig, open_session
from services.contract import (
    DEFAULT_VEHICLE,
    Command,
    EpisodeEvent,
    GroundingMessage,
    VehicleId,
    VehicleState,
    camera_key,
    command_key,
    decode_frame,
    decode_message,
    episode_key,
    grounding_key,
    state_key,
)
from services.errors import SGNavError
from services.recording import CHANNELS, EpisodeMessages, Out, Recorder, topic

log = logging.getLogger("sgnav.view")

DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
#: How often the latest scene markers are sent again (wall seconds).
SCENE_REPEAT_S = 2.0
#: Non-frame messages waiting for the worker; beyond this the newest are dropped (and counted).
QUEUE_SIZE = 1024
POLL_S = 0.2


class ViewConfig(BaseModel):
    """What ``sgnav view`` relays and where it serves it."""

    model_config = ConfigDict(extra="forbid")

    vehicle: VehicleId = DEFAULT_VEHICLE
    host: str = DEFAULT_HOST
    port: int = Field(DEFAULT_PORT, ge=0, le=65535, description="0: any free port")
    bus: BusConfig = Field(
        default_factory=lambda: BusConfig(mode="peer", connect=[DEFAULT_ENDPOINT], connect_timeout_ms=-1)
    )
    serve: bool = True
    record: Path | None = Field(None, description="Also write what is relayed to this MCAP file")
    scene: tuple[int, str, str, int] | None = Field(
        None,
        description="(task, layout, distractors, seed) of the episode, sent at start (a reset may be missed)",
    )


class LiveView:
    """The relay: ``start()``, then ``stop()`` (or use it as a context manager)."""

    def __init__(self, config: ViewConfig) -> None:
        self.config = config
        self.messages = EpisodeMessages(config.vehicle)
        self.relayed: dict[str, int] = {}
        self.dropped = 0
        self.errors = 0
        self._queue: queue.Queue[tuple[str, bytes]] = queue.Queue(maxsize=QUEUE_SIZE)
        self._frame_lock = threading.Lock()
        self._frame: bytes | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._stack: contextlib.ExitStack | None = None
        self._worker: threading.Thread | None = None
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._scene: Out | None = None
        self._recorder: Recorder | None = None
        self._scene_recorded = False
        self._scene_sent = 0.0

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The port the Foxglove server listens on (the real one when ``port=0`` was asked for)."""
        if self._server is None:
            raise RuntimeError("the live view is not started or does not serve")
        return int(self._server.port)

    def start(self) -> LiveView:
        stack = contextlib.ExitStack()
        try:
            if self.config.record is not None:
                self._recorder = stack.enter_context(
                    Recorder(self.config.record, vehicle=self.config.vehicle)
                )
            if self.config.scene is not None:
                task, layout, distractors, seed = self.config.scene
                event = EpisodeEvent(
                    vehicle=self.config.vehicle,
                    event="reset",
                    task=task,
                    layout=layout,
                    seed=seed,
                    info={"distractors": distractors},
                )
                self._scene = self._scene_for(event)
            if self.config.serve:
                self._start_server(stack)
            session = stack.enter_context(open_session(self.config.bus))
            vehicle = self.config.vehicle
            subscriptions = {
                "state": state_key(vehicle),
                "command": command_key(vehicle),
                "grounding": grounding_key(vehicle),
                "episode": episode_key(vehicle),
            }
            for kind, key in subscriptions.items():
                stack.enter_context(_undeclaring(session.declare_subscriber(key, self._enqueuer(kind))))
            stack.enter_context(_undeclaring(session.declare_subscriber(camera_key(vehicle), self._on_frame)))
            self._worker = threading.Thread(target=self._work, name="sgnav-view", daemon=True)
            self._worker.start()
            stack.callback(self._join_worker)
        except BaseException as error:
            stack.__exit__(type(error), error, error.__traceback__)  # a recording started is dropped
            self._server = None
            raise
        self._stack = stack
        return self

    def _start_server(self, stack: contextlib.ExitStack) -> None:
        import foxglove

        # Held for the server's life: dropping the Python context detaches its channels from it.
        context = self._context = foxglove.Context()
        try:
            server = foxglove.start_server(
                name="sgnav", host=self.config.host, port=self.config.port, context=context
            )
        except Exception as error:
            raise SGNavError(
                f"cannot start the Foxglove server on {self.config.host}:{self.config.port}: {error} "
                "(is the port taken? pass --port)"
            ) from None
        self._server = server
        stack.callback(server.stop)
        for name, (_, typename) in CHANNELS.items():
            schema = foxglove.Schema(
                name=typename, encoding="ros2msg", data=ros2.message_definition(typename).encode("utf-8")
            )
            self._channels[name] = foxglove.Channel(
                topic(self.config.vehicle, name), schema=schema, message_encoding="cdr", context=context
            )

    def stop(self, flush_s: float = 0.5) -> None:
        """Stop relaying; messages already on their way get up to ``flush_s`` to arrive first."""
        if self._stack is not None and flush_s > 0:
            time.sleep(flush_s)
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()
        self._server = None

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _join_worker(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._worker is not None:
            self._worker.join(timeout=5.0)

    # ------------------------------------------------------------------ bus callbacks (enqueue only)
    def _enqueuer(self, kind: str):
        def callback(sample: Any) -> None:
            try:
                self._queue.put_nowait((kind, sample.payload.to_bytes()))
            except queue.Full:
                self.dropped += 1
            self._wake.set()

        return callback

    def _on_frame(self, sample: Any) -> None:
        with self._frame_lock:
            if self._frame is not None:
                self.dropped += 1
            self._frame = sample.payload.to_bytes()
        self._wake.set()

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(POLL_S)
            self._wake.clear()
            self._drain()
        self._drain()  # what arrived before the stop (the episode's end) is still relayed

    def _drain(self) -> None:
        while True:
            try:
                kind, payload = self._queue.get_nowait()
            except queue.Empty:
                break
            self._handle(kind, payload)
        with self._frame_lock:
            frame, self._frame = self._frame, None
        if frame is not None:
            self._handle("frame", frame)
        if self._scene is not None and time.monotonic() - self._scene_sent >= SCENE_REPEAT_S:
            self._send([self._scene], record=not self._scene_recorded)

    def _handle(self, kind: str, payload: bytes) -> None:
        try:
            if kind == "frame":
                header, rgb = decode_frame(payload)
                self._send(self.messages.frame(header.stamp_s, rgb, header.frame_id))
            elif kind == "state":
                state = decode_message(VehicleState, payload)
                self._send(self.messages.state(state.stamp_s, state))
            elif kind == "command":
                command = decode_message(Command, payload)
                self._send(self.messages.command(self.messages.last_time, command))
            elif kind == "grounding":
                message = decode_message(GroundingMessage, payload)
                self._send(self.messages.grounding(message.frame_stamp_s, message))
            elif kind == "episode":
                event = decode_message(EpisodeEvent, payload)
                if event.event == "reset":
                    self.messages.trajectory.clear()
                    self._scene = self._scene_for(event)
                    if self._scene is not None:
                        self._send([self._scene])
                self._send(self.messages.event(self.messages.last_time, event))
        except Exception as error:  # one bad message must not stop the relay
            self.errors += 1
            log.warning("dropped a %s message: %s", kind, error)

    def _scene_for(self, event: EpisodeEvent) -> Out | None:
        """The scene markers of a reset event's episode (None when it does not say which scene)."""
        if event.task is None or event.layout is None or event.seed is None:
            return None
        try:
            from sim_service.world import build_scene

            scene = build_scene(
                event.task, event.layout, str(event.info.get("distractors", "none")), event.seed
            )
        except Exception as error:
            log.warning("cannot rebuild the scene of task %s layout %s: %s", event.task, event.layout, error)
            return None
        return self.messages.scene(0.0, scene)[0]

    def _send(self, messages: list[Out], record: bool = True) -> None:
        now = time.time_ns()
        for message in messages:
            if self._channels:
                self._channels[message.channel].log(message.payload, log_time=now)
            if self._recorder is not None and record:
                self._recorder.write([message])
                if message.channel == "scene":
                    self._scene_recorded = True
            self.relayed[message.channel] = self.relayed.get(message.channel, 0) + 1
            if message.channel == "scene":
                self._scene_sent = time.monotonic()


@contextlib.contextmanager
def _undeclaring(subscriber: Any):
    try:
        yield subscriber
    finally:
        with contextlib.suppress(Exception):
            subscriber.undeclare()
