"""Dependencies of the route handlers: the app's service object and the optional bearer token."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request

from grounding_service.server.errors import UnauthorizedError
from grounding_service.server.service import GroundingService


def get_service(request: Request) -> GroundingService:
    """The :class:`GroundingService` the app was created with."""
    return request.app.state.service


ServiceDep = Annotated[GroundingService, Depends(get_service)]


def require_token(request: Request, service: ServiceDep) -> None:
    """When the server has a token, require ``Authorization: Bearer <token>`` (constant-time compare)."""
    token = service.config.token
    if token is None:
        return
    scheme, _, given = request.headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer" or not given:
        raise UnauthorizedError("missing bearer token: send 'Authorization: Bearer <token>'")
    if not hmac.compare_digest(given.strip().encode("utf-8"), token.get_secret_value().encode("utf-8")):
        raise UnauthorizedError("wrong bearer token")


Authorized = Depends(require_token)
