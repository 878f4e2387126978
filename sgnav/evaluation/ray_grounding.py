"""Grounding as a Ray actor pool for ``sgnav eval --ray --backend hf``.

With the hf backend (GroundingDINO or OWLv2 + CLIP) a model per worker process would need a GPU per
worker. Instead one :class:`GroundingServer` actor per GPU of the cluster (``num_gpus=1``; one on the
CPU where the cluster has none) holds the models, and every CPU episode worker grounds through it: the
worker's :class:`~grounding_service.pipeline.Grounder` runs prompts, filtering, verification decisions
and the target state itself, with a :class:`RemoteBackend` whose ``detect`` / ``verify`` /
``embed_text`` are calls to the actor. The actor is asynchronous: detections run as they arrive (the
models are thread-safe), and the CLIP verifications of concurrent workers are batched into one forward
pass of the image tower (up to ``max_batch`` requests, waiting at most ``batch_wait_s`` for company).

Results equal the in-process backend's up to floating-point rounding: a batched forward pass may round
differently from one of a single frame's crops (on a GPU most of all), which can move a similarity
sitting exactly on a threshold. The lite backend never goes through here: it stays in the worker.

A killed actor is restarted by Ray (``max_restarts``) and its unfinished calls retried
(``max_task_retries``); the worker's episode simply waits.
"""

from __future__ import annotations

import asyncio
import os
import uuid
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.ray_cluster import RaySettings, cluster_gpus
from sgnav.evaluation.episode_loop import EpisodeRunner, RecordingGrounder

#: Verification requests of different workers merged into one CLIP pass, at most.
MAX_BATCH = 32
#: How long the first verification request of a batch waits for others, seconds.
BATCH_WAIT_S = 0.002


class GroundingServer:
    """The Ray actor: one hf backend (loaded and warmed at start), serving many episode workers."""

    def __init__(self, hf_config_json: str, max_batch: int = MAX_BATCH, batch_wait_s: float = BATCH_WAIT_S):
        from grounding_service.backends.hf import HFBackend
        from grounding_service.backends.hf_config import HFBackendConfig
        from services.errors import SGNavError

        #: Why the models could not be loaded (missing weights ...): the driver reports it in one line
        #: instead of Ray restarting an actor that can only fail again.
        self.error: tuple[type, str] | None = None
        self.backend = HFBackend(HFBackendConfig.model_validate_json(hf_config_json))
        try:
            self.backend.warmup()
        except SGNavError as error:
            self.error = (type(error), str(error))
        self.max_batch = int(max_batch)
        self.batch_wait_s = float(batch_wait_s)
        self._queue: asyncio.Queue | None = None
        self._loop_task: asyncio.Task | None = None
        #: Sizes of the verification batches run so far (requests per CLIP pass).
        self.batch_sizes: list[int] = []

    def info(self) -> dict[str, Any]:
        if self.error is not None:
            return {"error": self.error}
        return {
            "name": self.backend.name,
            "threshold_defaults": dict(getattr(self.backend, "threshold_defaults", None) or {}),
            "device": str(self.backend.device),
            "pid": os.getpid(),
        }

    def stats(self) -> dict[str, Any]:
        return {
            "batches": len(self.batch_sizes),
            "requests": sum(self.batch_sizes),
            "sizes": self.batch_sizes,
        }

    async def detect(self, image: np.ndarray, positive: list[str], negative: list[str]) -> Any:
        return await asyncio.to_thread(self.backend.detect, image, positive, negative)

    async def embed_text(self, texts: list[str]) -> np.ndarray:
        return await asyncio.to_thread(self.backend.embed_text, texts)

    async def verify(self, image: np.ndarray, boxes: list[Any], prompts: list[str]) -> np.ndarray:
        if self._queue is None:
            self._queue = asyncio.Queue()
            self._loop_task = asyncio.get_running_loop().create_task(self._batches())
        future = asyncio.get_running_loop().create_future()
        self._queue.put_nowait((image, boxes, prompts, future))
        return await future

    async def _batches(self) -> None:
        assert self._queue is not None
        loop = asyncio.get_running_loop()
        while True:
            items = [await self._queue.get()]
            deadline = loop.time() + self.batch_wait_s
            while len(items) < self.max_batch:
                remaining = deadline - loop.time()
                if remaining <= 0:
                    break
                try:
                    items.append(await asyncio.wait_for(self._queue.get(), remaining))
                except TimeoutError:
                    break
            try:
                results = await asyncio.to_thread(verify_batch, self.backend, [i[:3] for i in items])
            except Exception as error:  # noqa: BLE001 - each caller gets the error of its batch
                for *_, future in items:
                    if not future.done():
                        future.set_exception(error)
                continue
            self.batch_sizes.append(len(items))
            for (*_, future), result in zip(items, results, strict=True):
                if not future.done():
                    future.set_result(result)


def verify_batch(backend: Any, requests: list[tuple[np.ndarray, list[Any], list[str]]]) -> list[np.ndarray]:
    """``backend.verify`` of several (image, boxes, prompts) requests with one CLIP image pass over all
    their crops (what :meth:`HFBackend.verify` does for one request, on the whole batch)."""
    from grounding_service.backends.hf import _check_image
    from grounding_service.backends.hf_verify import crops

    if not hasattr(backend, "_image_features"):  # not an hf backend: one call per request
        return [backend.verify(*request) for request in requests]
    models = backend._loaded()
    config = backend.config
    patches: list[np.ndarray] = []
    spans: list[tuple[int, int]] = []
    for image, boxes, prompts in requests:
        _check_image(image)
        start = len(patches)
        if boxes and prompts:
            patches.extend(crops(image, boxes, config.crop_margin, config.min_crop_px))
        spans.append((start, len(patches)))
    features = backend._image_features(models, patches) if patches else None
    results = []
    for (_image, boxes, prompts), (start, end) in zip(requests, spans, strict=True):
        text = backend.text_cache.get(list(prompts), lambda batch: backend._text_features(models, batch))
        if end == start or features is None:
            results.append(np.zeros((len(boxes), len(prompts)), dtype=np.float32))
        else:
            results.append(np.clip(features[start:end] @ text.T, -1.0, 1.0).astype(np.float32))
    return results


# --------------------------------------------------------------------------- worker side
class RemoteBackend:
    """A :class:`GroundingBackend` whose model calls go to a :class:`GroundingServer` actor."""

    def __init__(self, handle: Any, info: dict[str, Any]) -> None:
        self._handle = handle
        self.name = str(info.get("name", "hf"))
        self.threshold_defaults = dict(info.get("threshold_defaults") or {})
        self.device = str(info.get("device", "remote"))

    def detect(self, image: np.ndarray, positive: list[str], negative: list[str]) -> Any:
        import ray

        return ray.get(
            self._handle.detect.remote(np.ascontiguousarray(image), list(positive), list(negative))
        )

    def verify(self, image: np.ndarray, boxes: list[Any], prompts: list[str]) -> np.ndarray:
        import ray

        boxes = [tuple(float(v) for v in box) for box in boxes]
        return ray.get(self._handle.verify.remote(np.ascontiguousarray(image), boxes, list(prompts)))

    def embed_text(self, texts: list[str]) -> np.ndarray:
        import ray

        return ray.get(self._handle.embed_text.remote(list(texts)))

    def warmup(self) -> None:
        """The actor warmed its models when it started."""


@dataclass(frozen=True)
class GroundingPool:
    """The grounding actors and what the workers need to know of them."""

    handles: tuple[Any, ...]
    info: dict[str, Any]
    #: Names this pool (a worker's cached runner is rebuilt for a new pool).
    token: str = ""

    def pick(self) -> Any:
        """The actor of this worker process (workers spread over the actors by process id)."""
        return self.handles[os.getpid() % len(self.handles)]


class RemoteGroundingRunner(EpisodeRunner):
    """An :class:`EpisodeRunner` whose grounders use a :class:`GroundingPool` actor as their backend."""

    def __init__(self, pool: GroundingPool, **runner_kwargs: Any) -> None:
        super().__init__(**runner_kwargs)
        self._pool = pool
        self._remote = RemoteBackend(pool.pick(), pool.info)

    def grounder(self, variant: str) -> RecordingGrounder:
        if variant not in self._grounders:
            from grounding_service.pipeline import Grounder

            self._grounders[variant] = RecordingGrounder(
                Grounder(self.grounding(variant), backend=self._remote)
            )
        return self._grounders[variant]


# --------------------------------------------------------------------------- driver side
def start_grounding_pool(
    ray: Any, runner_kwargs: dict[str, Any], settings: RaySettings, actors: int | None = None
) -> GroundingPool:
    """Start one grounding actor per GPU of the cluster (one on the CPU where there is none) and wait
    until their models are loaded and warm."""
    config = EpisodeRunner(**runner_kwargs).grounding("full")
    gpus = int(cluster_gpus(ray))
    count = actors if actors is not None else max(1, gpus)
    server = ray.remote(GroundingServer).options(
        # on a GPU the actor mostly waits for the device: it takes no CPU from the episode workers
        num_cpus=0 if gpus >= 1 else 1,
        num_gpus=1 if gpus >= 1 else 0,
        max_restarts=settings.max_retries,
        max_task_retries=settings.max_retries,
        max_concurrency=256,
        name=None,
    )
    hf_json = config.hf.model_dump_json()
    handles = tuple(server.remote(hf_json) for _ in range(count))
    infos = ray.get([h.info.remote() for h in handles])
    pool = GroundingPool(handles, infos[0], uuid.uuid4().hex)
    failed = next((info["error"] for info in infos if "error" in info), None)
    if failed is not None:
        stop_grounding_pool(ray, pool)
        kind, message = failed
        raise kind(f"the grounding actor could not load the hf models: {message}")
    return pool


def stop_grounding_pool(ray: Any, pool: GroundingPool) -> None:
    """End the pool's actors (they would otherwise live as long as the Ray session)."""
    for handle in pool.handles:
        ray.kill(handle, no_restart=True)
