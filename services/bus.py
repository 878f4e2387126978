"""Zenoh session configuration shared by every service.

Multicast scouting is off by default: opening drops from ~500 ms to ~1 ms, and multicast does not
cross a Docker bridge network anyway. Peers find each other through explicit endpoints.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
#: How long a session waits for a peer to come up before failing (ms); -1 waits forever.
DEFAULT_CONNECT_TIMEOUT_MS = 3000


class BusConfig(BaseModel):
    """How a process joins the Zenoh bus."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=list, description="Endpoints to listen on (tcp/127.0.0.1:7447)")
    connect: list[str] = Field(default_factory=list, description="Endpoints to connect to")
    multicast_scouting: bool = False
    connect_timeout_ms: int = DEFAULT_CONNECT_TIMEOUT_MS

    def to_zenoh(self) -> Any:
        """A ``zenoh.Config`` for this bus configuration (imports zenoh lazily)."""
        import zenoh

        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(self.connect))
            config.insert_json5("connect/timeout_ms", json.dumps(self.connect_timeout_ms))
        return config


def parse_endpoints(text: str | None) -> list[str]:
    """Comma-separated endpoint list from a CLI flag."""
    return [part.strip() for part in (text or "").split(",") if part.strip()]


@contextlib.contextmanager
def open_session(config: BusConfig) -> Iterator[Any]:
    """Open a Zenoh session and always close it: an unclosed session with a callback
    subscriber keeps the process alive forever."""
    import zenoh

    session = zenoh.open(config.to_zenoh())
    try:
        yield session
    finally:
        session.close()
