"""Sessions (vehicles): the description grounded for each, the HTTP twin of the bus's description key."""

from __future__ import annotations

from dataclasses import asdict
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Path, Request, Response

from grounding_service.server.deps import ServiceDep
from grounding_service.server.errors import NotFoundError
from grounding_service.server.parsing import read_json
from grounding_service.server.schemas import SESSION_ERRORS, DescriptionBody, SessionOut, json_request_body
from services.contract import VEHICLE_ID_PATTERN

router = APIRouter(prefix="/sessions", tags=["sessions"], responses=SESSION_ERRORS)
SessionId = Annotated[str, Path(pattern=VEHICLE_ID_PATTERN, description="Session (vehicle) id, e.g. asv0")]


# The body is read by ``read_json`` (pydantic-core's parser, limits and messages as on /ground), not by
# FastAPI, whose json.loads answers deep nesting with a bare 400 and a disconnect with a 400.
_DESCRIPTION_BODY = json_request_body(DescriptionBody)


@router.put("/{session_id}/description", response_model=SessionOut, openapi_extra=_DESCRIPTION_BODY)
@router.post("/{session_id}/description", response_model=SessionOut, openapi_extra=_DESCRIPTION_BODY)
async def set_description(session_id: SessionId, request: Request, service: ServiceDep) -> SessionOut:
    """Set the description grounded for a session; a new one resets its target cache."""
    sessions = service.require_ready()
    body: DescriptionBody = await read_json(request, DescriptionBody)
    info = await anyio.to_thread.run_sync(sessions.set_description, session_id, body.description)
    return SessionOut(**asdict(info))


@router.get("/{session_id}", response_model=SessionOut)
async def get_session(session_id: SessionId, service: ServiceDep) -> SessionOut:
    """What the server remembers of a session: description, frames grounded, idle time."""
    info = service.require_ready().info(session_id)
    if info is None:
        raise NotFoundError(f"session {session_id!r} is unknown (never used, expired or deleted)")
    return SessionOut(**asdict(info))


@router.delete("/{session_id}", status_code=204, response_class=Response)
async def delete_session(session_id: SessionId, service: ServiceDep) -> Response:
    """Forget a session: its description and target cache."""
    sessions = service.require_ready()
    if not await anyio.to_thread.run_sync(sessions.drop, session_id):
        raise NotFoundError(f"session {session_id!r} is unknown (never used, expired or deleted)")
    return Response(status_code=204)
