"""Request and response models of the HTTP API (the grounding result itself is the shared contract's)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from services.contract import VEHICLE_ID_PATTERN, GroundingResult

DESCRIPTION_HELP = "The operator's target description, e.g. 'the yellow patrol boat' (1-2000 characters)"
SESSION_HELP = "Session (vehicle) id: keys the target cache and description across calls, e.g. 'asv0'"
BACKEND_HELP = (
    "Optional: the backend this request expects ('lite' or 'hf'); refused if the server runs another"
)


class GroundJSONRequest(BaseModel):
    """``POST /ground`` as JSON: a base64 PNG/JPEG and the description."""

    model_config = ConfigDict(extra="forbid")

    image_b64: str = Field(
        description="PNG or JPEG file, base64 (a data:image/...;base64, prefix is accepted)"
    )
    description: str | None = Field(default=None, description=DESCRIPTION_HELP)
    session: str | None = Field(default=None, description=SESSION_HELP, pattern=VEHICLE_ID_PATTERN)
    backend: str | None = Field(default=None, description=BACKEND_HELP)


class BatchItem(BaseModel):
    """One frame of a batch; description and session default to the batch's."""

    model_config = ConfigDict(extra="forbid")

    image_b64: str
    description: str | None = None
    session: str | None = Field(default=None, pattern=VEHICLE_ID_PATTERN)


class BatchJSONRequest(BaseModel):
    """``POST /ground/batch`` as JSON: frames grounded in order (one session's frames are sequential)."""

    model_config = ConfigDict(extra="forbid")

    items: list[BatchItem] = Field(min_length=1)
    description: str | None = Field(default=None, description=DESCRIPTION_HELP)
    session: str | None = Field(default=None, description=SESSION_HELP, pattern=VEHICLE_ID_PATTERN)
    backend: str | None = Field(default=None, description=BACKEND_HELP)


class BatchResult(BaseModel):
    """Results in the order of the request's frames."""

    results: list[GroundingResult]


class DescriptionBody(BaseModel):
    """A description for one session/vehicle (the HTTP twin of ``DescriptionMessage`` on the bus)."""

    model_config = ConfigDict(extra="forbid")

    description: str = Field(min_length=1, max_length=2000, description=DESCRIPTION_HELP)


class SessionOut(BaseModel):
    session: str
    description: str | None
    frames: int = Field(description="Frames grounded in this session")
    idle_s: float = Field(description="Seconds since the last call")
    expires_in_s: float = Field(description="Seconds until the session expires unless used")


class Health(BaseModel):
    status: str


class Readiness(BaseModel):
    status: str
    backend: str | None = None
    detail: str | None = None


class ErrorDetail(BaseModel):
    code: str
    message: str
    field: str | None = None


class ErrorResponse(BaseModel):
    error: ErrorDetail


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    text = {
        400: "Malformed request (bad JSON: too deep, too long a number, invalid Unicode; bad multipart; "
        "or a backend this server does not run)",
        401: "Missing or wrong bearer token",
        404: "Unknown session",
        408: "The request body did not arrive within the body-read deadline",
        413: "Body too large, or image over the pixel limit",
        415: "Not multipart/form-data or application/json, or the image is not PNG/JPEG",
        422: "A field is missing or invalid (the message names it)",
        503: "Not ready, or overloaded: retry after the Retry-After header's seconds",
    }
    return {code: {"model": ErrorResponse, "description": text[code]} for code in codes}


GROUND_ERRORS = _errors(400, 401, 408, 413, 415, 422, 503)
SESSION_ERRORS = _errors(400, 401, 404, 408, 413, 415, 422)


def inline_schema(model: type[BaseModel]) -> dict[str, Any]:
    """The model's JSON schema with its ``$defs`` substituted in place (self-contained in OpenAPI)."""
    schema = model.model_json_schema()
    definitions = schema.pop("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            reference = node.get("$ref", "")
            if reference.startswith("#/$defs/"):
                return resolve(definitions[reference.removeprefix("#/$defs/")])
            return {key: resolve(value) for key, value in node.items()}
        if isinstance(node, list):
            return [resolve(item) for item in node]
        return node

    return resolve(schema)


def ground_request_body(multipart_fields: dict[str, Any], json_model: type[BaseModel]) -> dict[str, Any]:
    """OpenAPI ``requestBody`` offering both multipart and JSON forms of one endpoint."""
    return {
        "requestBody": {
            "required": True,
            "content": {
                "multipart/form-data": {
                    "schema": {"type": "object", "properties": multipart_fields, "required": ["image"]},
                },
                "application/json": {"schema": inline_schema(json_model)},
            },
        }
    }


def json_request_body(json_model: type[BaseModel]) -> dict[str, Any]:
    """OpenAPI ``requestBody`` of a JSON-only endpoint whose body the handler reads itself."""
    return {
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": inline_schema(json_model)}},
        }
    }


GROUND_MULTIPART = {
    "image": {"type": "string", "format": "binary", "description": "PNG or JPEG file"},
    "description": {"type": "string", "description": DESCRIPTION_HELP},
    "session": {"type": "string", "description": SESSION_HELP},
    "backend": {"type": "string", "description": BACKEND_HELP},
}
BATCH_MULTIPART = {
    "image": {
        "type": "array",
        "items": {"type": "string", "format": "binary"},
        "description": "PNG/JPEG files",
    },
    "description": {"type": "string", "description": DESCRIPTION_HELP},
    "session": {"type": "string", "description": SESSION_HELP},
    "backend": {"type": "string", "description": BACKEND_HELP},
}
