"""Configuration of the grounding server: one pydantic model, built once by the CLI (or a test), passed down.

Nothing here reads the environment: ``sgnav serve`` reads the bearer token (``--token-file`` or
``SGNAV_API_TOKEN``) once and puts it into :class:`ServerConfig`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, RootModel, SecretStr, model_validator

from grounding_service.config import GroundingConfig
from services.bus import BusConfig
from services.config import load_file, validate
from services.errors import ConfigError
from services.images import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000
#: Largest request body accepted, in bytes (a 640x480 PNG is ~0.3-0.9 MB; base64 adds a third).
MAX_BODY_BYTES = 16 * 1024 * 1024
# MAX_IMAGE_PIXELS and MAX_IMAGE_SIDE are the project's one image limit (services.images): a server may
# lower them in its config, never raise them.
#: Frames in one ``POST /ground/batch`` call.
MAX_BATCH_ITEMS = 16
#: Model calls running at once (threads); further admitted requests wait in a bounded queue. One per
#: core of the 2-core target: the pipeline's Python parts share the GIL, so more threads only contend.
MAX_CONCURRENCY = 2
#: Requests allowed to wait for a model slot; beyond that the server answers 503 with Retry-After.
MAX_QUEUE = 64
#: Seconds a client should wait after a 503 before retrying (the Retry-After header).
RETRY_AFTER_S = 1
#: Sessions (vehicles) remembered at once; the least recently used one is dropped beyond this.
MAX_SESSIONS = 4096
#: How often idle sessions are swept, in seconds.
SESSION_SWEEP_S = 10.0
#: Instance name of the liveliness token ``sgnav/alive/grounding/{instance}``.
DEFAULT_INSTANCE = "grounding0"
#: Seconds a client may take to send a request's head (request line and headers); then it is disconnected.
HEADER_TIMEOUT_S = 10.0
#: Seconds a client may take to send a request's body once the app starts reading it; then 408.
BODY_TIMEOUT_S = 30.0
#: Seconds an idle keep-alive connection stays open.
KEEP_ALIVE_TIMEOUT_S = 5
#: Open connections (and requests in progress) per process; beyond this uvicorn answers 503.
MAX_CONNECTIONS = 256
#: Largest request head (request line and headers), bytes; beyond this 431 and the connection is closed.
MAX_HEADER_BYTES = 64 * 1024
#: Stream workers beat at least this often (s); the supervisor checks them as often.
HEARTBEAT_S = 0.5
#: A stream worker busy on one frame for longer than this (s) counts as stuck: it is replaced, and the
#: liveliness token is withdrawn until a worker beats again. Far above the slowest backend's frame (hf on a
#: CPU: ~30 s).
STUCK_AFTER_S = 120.0
#: Vehicles with a frame waiting in the stream's scheduler at most (newest frame each); beyond this a new
#: vehicle's frame is dropped (one that was grounded before displaces one that never was).
MAX_PENDING_VEHICLES = 64


class LimitsConfig(BaseModel):
    """Input limits of the HTTP API."""

    model_config = ConfigDict(extra="forbid")

    max_body_bytes: int = Field(default=MAX_BODY_BYTES, gt=0, description="Largest request body (bytes)")
    max_image_pixels: int = Field(
        default=MAX_IMAGE_PIXELS, gt=0, le=MAX_IMAGE_PIXELS, description="Largest decoded image (pixels)"
    )
    max_image_side: int = Field(
        default=MAX_IMAGE_SIDE, gt=0, le=MAX_IMAGE_SIDE, description="Largest image side (pixels)"
    )
    max_batch_items: int = Field(default=MAX_BATCH_ITEMS, gt=0, le=256)


class HttpConfig(BaseModel):
    """Connection limits and read deadlines of the HTTP server (uvicorn plus the app's middleware)."""

    model_config = ConfigDict(extra="forbid")

    header_timeout_s: float = Field(default=HEADER_TIMEOUT_S, gt=0, le=3600)
    body_timeout_s: float = Field(default=BODY_TIMEOUT_S, gt=0, le=3600)
    keep_alive_timeout_s: int = Field(default=KEEP_ALIVE_TIMEOUT_S, ge=1, le=3600)
    max_connections: int = Field(default=MAX_CONNECTIONS, ge=1, le=100_000)
    max_header_bytes: int = Field(default=MAX_HEADER_BYTES, ge=1024, le=16 * 1024 * 1024)


class ConcurrencyConfig(BaseModel):
    """Bounded concurrency: ``max_concurrency`` model calls at once, ``max_queue`` waiting, then 503."""

    model_config = ConfigDict(extra="forbid")

    max_concurrency: int = Field(default=MAX_CONCURRENCY, ge=1, le=256)
    max_queue: int = Field(default=MAX_QUEUE, ge=0, le=100_000)
    retry_after_s: int = Field(default=RETRY_AFTER_S, ge=1, le=3600)
    stuck_after_s: float = Field(
        default=STUCK_AFTER_S, gt=0, description="A model call running longer makes /readyz answer 503"
    )


class StreamConfig(BaseModel):
    """The Zenoh grounding stream: where it joins the bus and how it announces itself."""

    model_config = ConfigDict(extra="forbid")

    bus: BusConfig = Field(default_factory=BusConfig)
    instance: str = Field(default=DEFAULT_INSTANCE, pattern=r"^[A-Za-z0-9_-]{1,64}$")
    workers: int = Field(default=1, ge=1, le=64, description="Threads grounding frames (one vehicle each)")
    heartbeat_s: float = Field(default=HEARTBEAT_S, gt=0, le=60)
    stuck_after_s: float = Field(default=STUCK_AFTER_S, gt=0)
    max_pending_vehicles: int = Field(default=MAX_PENDING_VEHICLES, ge=1, le=100_000)
    ros2: bool = Field(
        default=False,
        description="Also answer ROS 2 vehicles: CDR on the zenoh-bridge-ros2dds keys (services.ros2_bridge)",
    )


class ServerConfig(BaseModel):
    """Everything ``sgnav serve`` needs; YAML files hold the same fields (``--config``)."""

    model_config = ConfigDict(extra="forbid")

    host: str = DEFAULT_HOST
    port: int = Field(default=DEFAULT_PORT, ge=0, le=65535, description="0 picks a free port")
    workers: int = Field(default=1, ge=1, le=64, description="Server processes; each loads the models once")
    grounding: GroundingConfig = Field(default_factory=GroundingConfig)
    limits: LimitsConfig = Field(default_factory=LimitsConfig)
    concurrency: ConcurrencyConfig = Field(default_factory=ConcurrencyConfig)
    http: HttpConfig = Field(default_factory=HttpConfig)
    max_sessions: int = Field(default=MAX_SESSIONS, ge=1)
    session_sweep_s: float = Field(default=SESSION_SWEEP_S, gt=0)
    token: SecretStr | None = Field(
        default=None, description="Bearer token required on /ground, /sessions, /metrics"
    )
    public_docs: bool = Field(
        default=True, description="/docs, /redoc and /openapi.json answer without the token (False: with it)"
    )
    zenoh: bool = Field(default=False, description="Also run the Zenoh grounding stream in this process")
    stream: StreamConfig = Field(default_factory=StreamConfig)
    log_level: str = Field(default="info", pattern=r"^(critical|error|warning|info|debug)$")

    @model_validator(mode="after")
    def _one_stream_per_process_group(self) -> ServerConfig:
        if self.zenoh and self.workers > 1:
            raise ValueError(
                f"--zenoh runs one grounding stream per process; with workers={self.workers} each one would "
                "ground every frame: use --workers 1, or run `sgnav ground stream` separately"
            )
        if self.token is not None and not self.token.get_secret_value().strip():
            raise ValueError("the bearer token is empty: put a non-empty token in the token file")
        return self


def load_server_config(path: str | Path | None) -> ServerConfig:
    """A :class:`ServerConfig` from a YAML/JSON file, or the defaults when ``path`` is None.

    The file is either a ServerConfig (top-level keys such as ``grounding``, ``limits``, ``port``) or
    a plain GroundingConfig, the same file ``sgnav ground --config`` takes; mixing the two is refused.
    """
    if path is None:
        return ServerConfig()
    data = load_file(_AnyMapping, path).root
    server_keys = set(data) & set(ServerConfig.model_fields)
    grounding_keys = set(data) & set(GroundingConfig.model_fields)
    if server_keys and grounding_keys:
        raise ConfigError(
            f"{path}: mixes server keys {sorted(server_keys)} with grounding keys {sorted(grounding_keys)}: "
            "put the grounding ones under 'grounding:'"
        )
    if grounding_keys:
        return validate(ServerConfig, {"grounding": data}, str(path))
    return validate(ServerConfig, data, str(path))


class _AnyMapping(RootModel[dict[str, Any]]):
    """Any YAML mapping (validated properly once its kind is known)."""


def read_token_file(path: str | Path) -> str:
    """The bearer token in ``path`` (surrounding whitespace stripped)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--token-file {path}: no such file")
    token = path.read_text(encoding="utf-8").strip()
    if not token:
        raise ConfigError(f"--token-file {path}: the file is empty; put the token on its first line")
    return token
