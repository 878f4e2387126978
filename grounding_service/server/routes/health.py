"""``/healthz`` (process up), ``/readyz`` (backend loaded and warmed) and ``/metrics`` (Prometheus)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse
from prometheus_client import CONTENT_TYPE_LATEST

from grounding_service.server.deps import ServiceDep
from grounding_service.server.errors import error_body
from grounding_service.server.schemas import ErrorResponse, Health, Readiness

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """The process is up and answering."""
    return Health(status="ok")


@router.get("/readyz", response_model=Readiness, responses={503: {"model": ErrorResponse}})
async def readyz(service: ServiceDep) -> Readiness | JSONResponse:
    """200 once the backend's models are loaded and warmed and every worker can ground; 503 (with
    Retry-After) until then, and again while a model call is stuck or a stream worker is dead or stuck."""
    if service.ready:
        problem = service.health_problem()
        service.metrics.ready.set(0 if problem else 1)
        if problem is None:
            return Readiness(status="ready", backend=service.backend_name)
        code, message = problem
        retry = str(service.config.concurrency.retry_after_s)
        return JSONResponse(error_body(code, message), 503, headers={"Retry-After": retry})
    if service.failure:
        message = f"backend {service.config.grounding.backend!r} failed to load: {service.failure}"
        return JSONResponse(error_body("backend_failed", message), 503, headers={"Retry-After": "60"})
    message = f"backend {service.config.grounding.backend!r} is loading and warming up"
    retry = str(service.config.concurrency.retry_after_s)
    return JSONResponse(error_body("not_ready", message), 503, headers={"Retry-After": retry})


@router.get("/metrics", response_class=Response)
async def metrics(service: ServiceDep) -> Response:
    """Prometheus metrics: requests by route and status, latency per route and per grounding stage."""
    return Response(service.metrics.exposition(), media_type=CONTENT_TYPE_LATEST)
