"""Shared pieces of the grounding-server tests: a real uvicorn server in a thread, test backends, frames.

Collected by pytest but holds no tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np
import uvicorn

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.app import create_app
from grounding_service.server.runner import uvicorn_settings
from grounding_service.server.service import GroundingService
from grounding_service.server.settings import ServerConfig
from tests.conftest import free_port
from tests.grounding_synth import Obj, SynthBackend, draw_scene

WAIT_S = 30.0


class GatedBackend:
    """A real backend that holds every call until its gates open: makes slow models and slow warm-ups on cue.

    It delegates the actual work to ``inner`` (a real backend), so results are the real ones.
    """

    def __init__(self, inner: object, hold_warmup: bool = False, hold_detect: bool = False) -> None:
        self.inner = inner
        self.name = getattr(inner, "name", "lite")
        self.warmup_gate = threading.Event()
        self.detect_gate = threading.Event()
        if not hold_warmup:
            self.warmup_gate.set()
        if not hold_detect:
            self.detect_gate.set()
        self.detect_entered = threading.Semaphore(0)
        self.active = 0
        self.peak_active = 0
        self._lock = threading.Lock()

    def warmup(self) -> None:
        assert self.warmup_gate.wait(WAIT_S), "warm-up gate never opened"
        self.inner.warmup()

    def detect(self, image, positive, negative):
        with self._lock:
            self.active += 1
            self.peak_active = max(self.peak_active, self.active)
        self.detect_entered.release()
        try:
            assert self.detect_gate.wait(WAIT_S), "detect gate never opened"
            return self.inner.detect(image, positive, negative)
        finally:
            with self._lock:
                self.active -= 1

    def verify(self, image, boxes, prompts):
        return self.inner.verify(image, boxes, prompts)

    def embed_text(self, texts):
        return self.inner.embed_text(texts)


def synth_backend() -> SynthBackend:
    """The grounding tests' real pixel backend for ``draw_scene`` frames (no weights needed)."""
    return SynthBackend()


def synth_grounder(config: GroundingConfig) -> Grounder:
    """A Grounder on :func:`synth_backend`: an importable factory, as ``--workers`` processes need."""
    return Grounder(config, synth_backend())


@dataclass
class RunningServer:
    """A uvicorn server on a free loopback port, serving one app."""

    url: str
    service: GroundingService
    server: SignallingServer


class SignallingServer(uvicorn.Server):
    """uvicorn.Server that sets ``listening`` once its socket accepts connections (no polling)."""

    def __init__(self, config: uvicorn.Config) -> None:
        super().__init__(config)
        self.listening = threading.Event()

    async def startup(self, sockets=None) -> None:
        await super().startup(sockets)
        self.listening.set()


@contextlib.contextmanager
def serve(
    config: ServerConfig | None = None, backend: object | None = None, wait_ready: bool = True
) -> Iterator[RunningServer]:
    """Run the grounding app under a real uvicorn server in a background thread."""
    config = (config or ServerConfig()).model_copy(update={"port": free_port()})
    grounder_backend = backend

    def factory(grounding: GroundingConfig) -> Grounder:
        return Grounder(grounding, backend=grounder_backend)

    app = create_app(config, grounder_factory=factory)
    server = SignallingServer(
        uvicorn.Config(
            app,
            host="127.0.0.1",
            port=config.port,
            log_level="warning",
            lifespan="on",
            **uvicorn_settings(config),  # the connection limits and deadlines `sgnav serve` runs with
        )
    )
    thread = threading.Thread(target=server.run, name="uvicorn-test", daemon=True)
    thread.start()
    try:
        assert server.listening.wait(WAIT_S), "uvicorn did not start"
        service: GroundingService = app.state.service
        if wait_ready:
            assert service.settled.wait(WAIT_S) and service.ready, f"backend not ready: {service.failure}"
        yield RunningServer(f"http://127.0.0.1:{config.port}", service, server)
    finally:
        server.should_exit = True
        thread.join(WAIT_S)


# --------------------------------------------------------------------------- frames
#: Scene of the server tests: the yellow patrol boat is the target, a red buoy a distractor.
TARGET = Obj("patrol_boat", "yellow", 260, 330, 60)
DISTRACTOR = Obj("buoy", "red", 480, 300, 40)


def harbour_frame(width: int = 640, height: int = 480, target: bool = True, seed: int = 0) -> np.ndarray:
    """A synthetic harbour frame (sky, sea, flat shapes); ``seed`` shifts the target a little."""
    scale = width / 640
    boat = Obj(
        TARGET.category,
        TARGET.colour,
        (TARGET.cx + 3 * (seed % 7)) * scale,
        TARGET.bottom * height / 480,
        TARGET.height * scale,
    )
    buoy = Obj(
        DISTRACTOR.category,
        DISTRACTOR.colour,
        DISTRACTOR.cx * scale,
        DISTRACTOR.bottom * height / 480,
        DISTRACTOR.height * scale,
    )
    image, _ = draw_scene([boat, buoy] if target else [buoy], size=(width, height))
    return image


def encode(image: np.ndarray, kind: str = ".png", quality: int = 90) -> bytes:
    """PNG or JPEG file bytes of an RGB image."""
    params = [int(cv2.IMWRITE_JPEG_QUALITY), quality] if kind == ".jpg" else []
    ok, buffer = cv2.imencode(kind, np.ascontiguousarray(image[:, :, ::-1]), params)
    assert ok
    return buffer.tobytes()


def png_bomb(width: int = 20000, height: int = 20000) -> bytes:
    """A real, valid 1-bit PNG of ``width`` x ``height`` zeros: tens of kilobytes, 1.2 GB as RGB."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    row = b"\x00" * (1 + (width + 7) // 8)
    compressor = zlib.compressobj(9)
    idat = b"".join(compressor.compress(row) for _ in range(height)) + compressor.flush()
    header = struct.pack(">IIBBBBB", width, height, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def run_async(coroutine):
    """Run a coroutine to completion from synchronous test code."""
    return asyncio.run(coroutine)
