"""Asynchronous grounding for the control client: HTTP (``POST /ground``) or an in-process Grounder.

Both hand back a ``concurrent.futures.Future`` at once; the control loop polls ``done()`` and never
waits. HTTP requests run on an asyncio loop in one background thread (``httpx.AsyncClient``); the
in-process grounder runs in one worker thread.
"""

from __future__ import annotations

import asyncio
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Protocol

import numpy as np

from services.contract import GroundingResult
from services.errors import ServiceUnavailableError


def _png(image: np.ndarray) -> bytes:
    """Lossless PNG bytes of an RGB frame (fast compression: the link is loopback or a LAN)."""
    import cv2

    ok, buffer = cv2.imencode(
        ".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1]
    )
    if not ok:
        raise ServiceUnavailableError("PNG encoding of the frame failed")
    return buffer.tobytes()


class GroundingLink(Protocol):
    """Where the control client sends frames to be grounded."""

    name: str

    def submit(self, image: np.ndarray, description: str, session: str) -> Future[GroundingResult]:
        """Start grounding ``image`` (HxWx3 uint8 RGB); the future holds the result or the error."""

    def reset_session(self, session: str) -> Future[None] | None:
        """Forget the session's cache (new episode). Best effort: never raises; a returned future
        completes once the cache is cleared."""

    def close(self) -> None:
        """Stop background work."""


class HttpGrounding:
    """``POST {url}/ground`` with the frame as a multipart PNG; one asyncio loop thread holds the pool.

    Args:
        url: Base URL of ``sgnav serve``, e.g. ``http://127.0.0.1:8000``.
        timeout_s: Per-request timeout (s): a slow server fails the request, the cache then ages.
        token: Bearer token if the server requires one.
    """

    name = "http"

    def __init__(self, url: str, timeout_s: float = 2.0, token: str | None = None) -> None:
        import httpx

        self.url = url.rstrip("/")
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="grounding-http", daemon=True)
        self._thread.start()
        headers = {"Authorization": f"Bearer {token}"} if token else {}

        async def _client() -> Any:
            return httpx.AsyncClient(base_url=self.url, timeout=timeout_s, headers=headers)

        self._client = asyncio.run_coroutine_threadsafe(_client(), self._loop).result()

    def submit(self, image: np.ndarray, description: str, session: str) -> Future[GroundingResult]:
        return asyncio.run_coroutine_threadsafe(self._post(image, description, session), self._loop)

    async def _post(self, image: np.ndarray, description: str, session: str) -> GroundingResult:
        import httpx

        # PNG keeps the pixels exact (the grounder saw raw frames in training); encoded in a worker thread
        # (OpenCV releases the GIL) and sent as multipart, which spares base64 and JSON work in this process.
        png = await asyncio.to_thread(_png, image)
        try:
            response = await self._client.post(
                "/ground",
                files={"image": ("frame.png", png, "image/png")},
                data={"description": description, "session": session},
            )
        except httpx.HTTPError as error:
            raise ServiceUnavailableError(
                f"grounding server {self.url}: {type(error).__name__}: {error}"
            ) from None
        if response.status_code != 200:
            raise ServiceUnavailableError(
                f"grounding server {self.url} answered {response.status_code}: {response.text[:200]}"
            )
        return GroundingResult.model_validate_json(response.content)

    def reset_session(self, session: str) -> Future[None]:
        async def _delete() -> None:
            try:
                await self._client.delete(f"/sessions/{session}")
            except Exception:  # noqa: BLE001 - best effort: the session also expires on the server
                pass

        return asyncio.run_coroutine_threadsafe(_delete(), self._loop)

    def close(self) -> None:
        async def _close() -> None:
            await self._client.aclose()

        try:
            asyncio.run_coroutine_threadsafe(_close(), self._loop).result(timeout=2.0)
        finally:
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=2.0)


class InprocGrounding:
    """An in-process :class:`~grounding_service.pipeline.Grounder` on one worker thread."""

    name = "inproc"

    def __init__(self, grounder: Any = None) -> None:
        if grounder is None:
            from grounding_service.pipeline import Grounder

            grounder = Grounder()
            grounder.warmup()
        self.grounder = grounder
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grounding-inproc")

    def submit(self, image: np.ndarray, description: str, session: str) -> Future[GroundingResult]:
        return self._pool.submit(self.grounder.ground, image, description, session)

    def reset_session(self, session: str) -> None:
        self.grounder.reset_session(session)
        return None

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


def make_link(
    target: str, timeout_s: float = 2.0, token: str | None = None, grounder: Any = None
) -> GroundingLink:
    """``inproc`` or an ``http(s)://`` URL -> the matching link."""
    if target == "inproc":
        return InprocGrounding(grounder)
    if target.startswith(("http://", "https://")):
        return HttpGrounding(target, timeout_s=timeout_s, token=token)
    from services.errors import ConfigError

    raise ConfigError(f"grounding {target!r} is invalid: use 'inproc' or a URL such as http://127.0.0.1:8000")
