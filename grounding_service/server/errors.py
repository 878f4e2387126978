"""HTTP meaning of the project's errors, and the one place that turns them into JSON responses.

Every error answer has the body ``{"error": {"code": ..., "message": ...}}`` (plus ``field`` when one
request field is to blame). Deep code raises ``services.errors`` classes; only this module knows HTTP.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.responses import Response

from services.errors import (
    ConfigError,
    ContractError,
    InputError,
    ModelNotFoundError,
    ServiceUnavailableError,
    SGNavError,
)

log = logging.getLogger("sgnav.server")


class RequestInputError(InputError):
    """A request is malformed; ``status_code`` says how (422 unless a subclass says otherwise)."""

    status_code = 422
    code = "invalid_input"

    def __init__(self, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.field = field


class BadRequestError(RequestInputError):
    status_code = 400
    code = "bad_request"


class PayloadTooLargeError(RequestInputError):
    status_code = 413
    code = "payload_too_large"


class UnsupportedMediaTypeError(RequestInputError):
    status_code = 415
    code = "unsupported_media_type"


class RequestTimeoutError(RequestInputError):
    """The client did not send its request body within the body-read deadline."""

    status_code = 408
    code = "request_timeout"


#: Status recorded for a request whose client went away before it was read (nginx's convention; the
#: client never sees it).
CLIENT_CLOSED_REQUEST = 499


class UnauthorizedError(SGNavError):
    """Missing or wrong bearer token."""

    status_code = 401
    code = "unauthorized"


class NotFoundError(SGNavError):
    status_code = 404
    code = "not_found"


class OverloadedError(ServiceUnavailableError):
    """Every model slot is busy and the wait queue is full."""

    code = "overloaded"

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class NotReadyError(ServiceUnavailableError):
    """The backend's models are still loading or warming up (or failed to load)."""

    code = "not_ready"

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


def error_body(code: str, message: str, field: str | None = None) -> dict[str, Any]:
    """The JSON body of every error answer."""
    error: dict[str, Any] = {"code": code, "message": message}
    if field is not None:
        error["field"] = field
    return {"error": error}


def status_of(error: SGNavError) -> tuple[int, str]:
    """HTTP status and error code for a project error."""
    explicit = getattr(error, "status_code", None)
    if explicit is not None:
        return explicit, error.code  # type: ignore[attr-defined]
    if isinstance(error, ContractError):
        return 422, "contract_violation"
    if isinstance(error, InputError):
        return 422, "invalid_input"
    if isinstance(error, ConfigError):
        return 400, "invalid_config"
    if isinstance(error, ModelNotFoundError):
        return 503, "model_not_found"
    if isinstance(error, ServiceUnavailableError):
        return 503, getattr(error, "code", "unavailable")
    return 500, "internal_error"


async def _sgnav_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, SGNavError)
    status, code = status_of(error)
    headers: dict[str, str] = {}
    if status == 503:
        headers["Retry-After"] = str(getattr(error, "retry_after_s", 1))
    if status == 401:
        headers["WWW-Authenticate"] = "Bearer"
    if status in (408, 413):
        headers["Connection"] = "close"  # the rest of the body is never read: the connection cannot be reused
    if isinstance(error, ServiceUnavailableError):
        # Loading, overload and missing models are answered states a client retries through, counted
        # in the metrics: logging each at error level floods the log exactly when the server is busiest.
        log.debug("%s %s: %s", request.method, request.url.path, error)
    elif status >= 500:
        log.error("%s %s: %s", request.method, request.url.path, error)
    return JSONResponse(error_body(code, str(error), getattr(error, "field", None)), status, headers=headers)


async def _validation_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, RequestValidationError)
    first = error.errors()[0]
    location = [str(part) for part in first.get("loc", ())]
    field = ".".join(location[1:] if len(location) > 1 else location) or None
    where = f"{location[0]} " if location else ""
    message = f"{where}field '{field}': {first.get('msg', 'invalid')}"
    return JSONResponse(error_body("invalid_input", message, field), 422)


async def _http_error(request: Request, error: Exception) -> JSONResponse:
    assert isinstance(error, StarletteHTTPException)
    code = {404: "not_found", 405: "method_not_allowed", 400: "bad_request"}.get(
        error.status_code, "http_error"
    )
    message = error.detail if isinstance(error.detail, str) else str(error.detail)
    if error.status_code == 404:
        message = f"no route {request.method} {request.url.path}: see /docs for the API"
    return JSONResponse(error_body(code, message), error.status_code, headers=getattr(error, "headers", None))


async def _client_disconnect(request: Request, error: Exception) -> Response:
    """A client that goes away mid-body is recorded as such (499 in the metrics), one line at debug."""
    log.debug("%s %s: the client disconnected before its request was read", request.method, request.url.path)
    return Response(status_code=CLIENT_CLOSED_REQUEST)


async def _unexpected(request: Request, error: Exception) -> JSONResponse:
    log.exception("unexpected error in %s %s", request.method, request.url.path)
    return JSONResponse(error_body("internal_error", f"internal error: {type(error).__name__}"), 500)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that give every error answer the same JSON shape."""
    app.add_exception_handler(SGNavError, _sgnav_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(ClientDisconnect, _client_disconnect)
    app.add_exception_handler(Exception, _unexpected)
