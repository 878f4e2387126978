"""Dependencies of the route handlers (the bearer token is checked by the middleware, see ``auth``)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from grounding_service.server.service import GroundingService


# ``async def``: FastAPI would run a plain ``def`` dependency in its thread pool, a thread hop per request.
async def get_service(request: Request) -> GroundingService:
    """The :class:`GroundingService` the app was created with."""
    return request.app.state.service


ServiceDep = Annotated[GroundingService, Depends(get_service)]
