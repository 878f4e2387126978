"""uvicorn's HTTP protocol with a deadline and a size cap on each request's head.

uvicorn closes idle keep-alive connections (``timeout_keep_alive``) but waits forever for a request head
that never completes, and keeps every header a client sends: a "slowloris" client (one header byte every
few seconds) or a stream of endless headers holds a connection and its memory indefinitely. This protocol
closes a connection whose request line and headers are not complete within ``header_timeout_s`` of the
connection opening (or of the request's first byte on a kept-alive connection), and answers 431 to a head
over ``max_header_bytes``. Body reads have their own deadline in the app's middleware.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

log = logging.getLogger("sgnav.server")


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """``HttpToolsProtocol`` plus the head deadline and size cap (pass them with ``functools.partial``)."""

    def __init__(
        self, *args: Any, header_timeout_s: float = 10.0, max_header_bytes: int = 64 * 1024, **kwargs: Any
    ) -> None:
        super().__init__(*args, **kwargs)
        self.header_timeout_s = header_timeout_s
        self.max_header_bytes = max_header_bytes
        self._head_timer: asyncio.TimerHandle | None = None
        self._head_bytes = 0
        self._head_too_large = False

    # ------------------------------------------------------------------ the head deadline
    def _arm_head_timer(self) -> None:
        if self._head_timer is None:
            self._head_timer = self.loop.call_later(self.header_timeout_s, self._head_timeout)

    def _disarm_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timeout(self) -> None:
        self._head_timer = None
        if not self.transport.is_closing():
            log.debug("closing %s: no complete request head in %g s", self.client, self.header_timeout_s)
            self.transport.close()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()  # a connection that never sends a byte is closed too

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_timer()
        super().connection_lost(exc)

    def on_message_begin(self) -> None:
        super().on_message_begin()
        self._head_bytes = 0
        self._arm_head_timer()

    def on_url(self, url: bytes) -> None:
        self._count_head(len(url))
        if not self._head_too_large:
            super().on_url(url)

    def on_header(self, name: bytes, value: bytes) -> None:
        self._count_head(len(name) + len(value) + 4)
        if not self._head_too_large:
            super().on_header(name, value)

    def on_headers_complete(self) -> None:
        self._disarm_head_timer()
        if self._head_too_large:
            return
        super().on_headers_complete()

    def on_body(self, body: bytes) -> None:
        if not self._head_too_large:  # a refused head has no request cycle to take a body
            super().on_body(body)

    def on_message_complete(self) -> None:
        if not self._head_too_large:
            super().on_message_complete()

    # ------------------------------------------------------------------ the head size cap
    def _count_head(self, size: int) -> None:
        self._head_bytes += size
        if self._head_bytes > self.max_header_bytes:
            self._head_too_large = True

    def data_received(self, data: bytes) -> None:
        if self._head_too_large:
            return
        super().data_received(data)
        if self._head_too_large and not self.transport.is_closing():
            self._disarm_head_timer()
            self._send_431()

    def _send_431(self) -> None:
        body = (
            b'{"error": {"code": "headers_too_large", "message": "the request line and headers exceed '
            + str(self.max_header_bytes).encode()
            + b' bytes"}}'
        )
        self.transport.write(
            b"HTTP/1.1 431 Request Header Fields Too Large\r\ncontent-type: application/json\r\n"
            b"connection: close\r\ncontent-length: " + str(len(body)).encode() + b"\r\n\r\n" + body
        )
        self.transport.close()
