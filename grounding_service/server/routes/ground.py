"""``POST /ground`` and ``POST /ground/batch``."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response

from grounding_service.server.deps import ServiceDep
from grounding_service.server.parsing import parse_batch, parse_ground
from grounding_service.server.schemas import (
    BATCH_MULTIPART,
    GROUND_ERRORS,
    GROUND_MULTIPART,
    BatchJSONRequest,
    BatchResult,
    GroundJSONRequest,
    ground_request_body,
)
from services.contract import GroundingResult

router = APIRouter(tags=["grounding"])


@router.post(
    "/ground",
    response_model=GroundingResult,
    responses=GROUND_ERRORS,
    openapi_extra=ground_request_body(GROUND_MULTIPART, GroundJSONRequest),
)
async def ground(request: Request, service: ServiceDep) -> Response:
    """Ground a description in one frame: the verified target box (pixels and normalised) and z_t."""
    job = await parse_ground(request, service.config.limits, service.backend_name)
    (result,) = await service.ground([job])
    # Already a validated GroundingResult: serialise once instead of re-validating it.
    return Response(result.model_dump_json(), media_type="application/json")


@router.post(
    "/ground/batch",
    response_model=BatchResult,
    responses=GROUND_ERRORS,
    openapi_extra=ground_request_body(BATCH_MULTIPART, BatchJSONRequest),
)
async def ground_batch(request: Request, service: ServiceDep) -> BatchResult:
    """Ground several frames in one call, in order; one bad frame refuses the whole batch."""
    jobs = await parse_batch(request, service.config.limits, service.backend_name)
    return BatchResult(results=await service.ground(jobs))
