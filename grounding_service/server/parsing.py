"""Reading ``/ground`` requests (multipart or JSON) into jobs; pixels are decoded later, in a thread."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, get_args

from fastapi import Request
from pydantic import BaseModel, ValidationError
from starlette.datastructures import FormData, UploadFile
from starlette.exceptions import HTTPException as StarletteHTTPException

from grounding_service.config import GroundingConfig
from grounding_service.server.errors import BadRequestError, RequestInputError, UnsupportedMediaTypeError
from grounding_service.server.schemas import BatchJSONRequest, GroundJSONRequest
from grounding_service.server.sessions import check_session_id
from grounding_service.server.settings import LimitsConfig

#: Backend names a request may ask for (the Grounder config's literal).
KNOWN_BACKENDS: tuple[str, ...] = tuple(get_args(GroundingConfig.model_fields["backend"].annotation))
#: Largest text part of a multipart body (bytes); descriptions are at most 2000 characters.
MAX_TEXT_PART_BYTES = 64 * 1024
_FORM_FIELDS = {"image", "description", "session", "backend"}


@dataclass
class GroundJob:
    """One frame to ground: still-encoded image bytes (or base64 text) plus its request fields."""

    payload: bytes | str
    description: str | None
    session: str | None
    field: str = "image"


def media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def check_backend(requested: str | None, served: str) -> None:
    """Refuse a request that names a backend this server does not run."""
    if requested is None or requested == served:
        return
    if requested not in KNOWN_BACKENDS:
        raise RequestInputError(
            f"backend {requested[:40]!r} is unknown: choose {' or '.join(KNOWN_BACKENDS)}, or leave it out",
            "backend",
        )
    if requested != served:
        raise BadRequestError(
            f"backend {requested!r} is not served here: this server runs {served!r} (start it with --backend "
            f"{requested})",
            "backend",
        )


def _first_error(error: ValidationError) -> RequestInputError:
    first = error.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or "<body>"
    return RequestInputError(f"field '{field}': {first['msg']}", field)


#: What the JSON parser's own messages mean, in words a client can act on (pydantic-core's parser
#: refuses nesting deeper than about 200 levels and integers longer than 4300 digits).
_JSON_PROBLEMS = (
    ("recursion limit", "it is nested too deeply (the limit is about 200 levels)"),
    ("number out of range", "a number is too long (the limit is 4300 digits)"),
    ("hex escape", "a \\u escape is a lone surrogate or incomplete (invalid Unicode)"),
    ("unicode", "it is not valid UTF-8 or has an invalid Unicode escape"),
    ("control character", "a string holds a raw control character"),
)


def _json_problem(message: str) -> str:
    """The parser's message, explained: ``Invalid JSON: <what> at line L column C``."""
    detail = message.removeprefix("Invalid JSON: ")
    lowered = detail.lower()
    for needle, meaning in _JSON_PROBLEMS:
        if needle in lowered:
            where = detail[detail.find(" at line ") :] if " at line " in detail else ""
            return f"{meaning}{where}"
    return detail


async def read_json(request: Request, model: type[BaseModel]) -> Any:
    """The JSON body validated into ``model``; 400 for bad JSON, 422 naming the bad field.

    The body is parsed by pydantic-core straight into the model: no Python recursion (a body nested
    100,000 deep is refused at the parser's depth limit), integers limited to 4300 digits, lone
    surrogates and invalid UTF-8 refused, each with a 400 that says which.
    """
    body = await request.body()
    if not body:
        raise BadRequestError("the JSON body is empty: send an object with image_b64 and description")
    try:
        return model.model_validate_json(body)
    except ValidationError as error:
        first = error.errors()[0]
        if first["type"] == "json_invalid":
            raise BadRequestError(f"the body is not valid JSON: {_json_problem(first['msg'])}") from None
        if first["type"] == "model_type" and not first["loc"]:
            kind = _JSON_KIND.get(type(first.get("input")), "a value")
            raise RequestInputError(f"the JSON body must be an object, not {kind}", "<body>") from None
        raise _first_error(error) from None


_JSON_KIND = {list: "an array", str: "a string", int: "a number", float: "a number", bool: "a boolean"}


async def read_form(request: Request, limits: LimitsConfig) -> FormData:
    """The multipart body; 400 if it is malformed, 422 for fields this API does not know."""
    try:
        form = await request.form(
            max_files=limits.max_batch_items,
            max_fields=len(_FORM_FIELDS) + 4,
            max_part_size=MAX_TEXT_PART_BYTES,
        )
    except StarletteHTTPException as error:
        raise BadRequestError(f"the multipart body is malformed: {error.detail}") from None
    unknown = sorted(set(form.keys()) - _FORM_FIELDS)
    if unknown:
        raise RequestInputError(
            f"unknown form field {unknown[0]!r}: send image, description and optionally session, backend",
            unknown[0],
        )
    return form


def _text(form: FormData, name: str) -> str | None:
    values = form.getlist(name)
    if not values:
        return None
    if len(values) > 1:
        raise RequestInputError(f"form field {name!r} is given {len(values)} times; send it once", name)
    value = values[0]
    if not isinstance(value, str):
        raise RequestInputError(f"form field {name!r} must be text, not a file", name)
    return value


async def _files(form: FormData, most: int) -> list[bytes]:
    values = form.getlist("image")
    if not values:
        raise RequestInputError("image is missing: send the frame as a file part named 'image'", "image")
    if len(values) > most:
        raise RequestInputError(f"{len(values)} image parts sent; at most {most} are accepted here", "image")
    files: list[bytes] = []
    for value in values:
        if not isinstance(value, UploadFile):
            raise RequestInputError(
                "image must be a file part (e.g. curl -F image=@frame.png), not text", "image"
            )
        files.append(await value.read())
    return files


def _session(value: str | None) -> str | None:
    return None if value is None else check_session_id(value)


def _unsupported(media: str) -> UnsupportedMediaTypeError:
    return UnsupportedMediaTypeError(
        f"content type {media or '(none)'!r} is not supported: send multipart/form-data (image, description) "
        "or application/json (image_b64 + description)",
        "content-type",
    )


async def parse_ground(request: Request, limits: LimitsConfig, served_backend: str) -> GroundJob:
    """One ``POST /ground`` request as a job."""
    media = media_type(request)
    if media == "multipart/form-data":
        form = await read_form(request, limits)
        (data,) = await _files(form, most=1)
        check_backend(_text(form, "backend"), served_backend)
        return GroundJob(data, _text(form, "description"), _session(_text(form, "session")))
    if media == "application/json":
        body: GroundJSONRequest = await read_json(request, GroundJSONRequest)
        check_backend(body.backend, served_backend)
        return GroundJob(body.image_b64, body.description, body.session, "image_b64")
    raise _unsupported(media)


async def parse_batch(request: Request, limits: LimitsConfig, served_backend: str) -> list[GroundJob]:
    """One ``POST /ground/batch`` request as jobs, in order."""
    media = media_type(request)
    if media == "multipart/form-data":
        form = await read_form(request, limits)
        files = await _files(form, most=limits.max_batch_items)
        check_backend(_text(form, "backend"), served_backend)
        description, session = _text(form, "description"), _session(_text(form, "session"))
        return [GroundJob(data, description, session, f"image[{i}]") for i, data in enumerate(files)]
    if media == "application/json":
        body: BatchJSONRequest = await read_json(request, BatchJSONRequest)
        check_backend(body.backend, served_backend)
        if len(body.items) > limits.max_batch_items:
            raise RequestInputError(
                f"{len(body.items)} items sent; at most {limits.max_batch_items} per batch", "items"
            )
        return [
            GroundJob(
                item.image_b64,
                item.description if item.description is not None else body.description,
                item.session if item.session is not None else body.session,
                f"items.{i}.image_b64",
            )
            for i, item in enumerate(body.items)
        ]
    raise _unsupported(media)
