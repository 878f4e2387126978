"""The SGNav wire contract: Zenoh key expressions, message schemas and codecs.

Every service imports this one module; nothing else defines a key or a payload layout.

Key expressions (``{v}`` is a vehicle id such as ``asv0``; ROS-friendly topic names)::

    sgnav/{v}/camera/image_raw          frame: binary frame codec below (raw rgb8 or jpeg)
    sgnav/{v}/state                     JSON VehicleState (pose, motion, o_env, episode step)
    sgnav/{v}/cmd_vel                   JSON Command ([delta, v_cmd] in [-1, 1])
    sgnav/{v}/episode                   JSON EpisodeEvent (reset / done with outcome)
    sgnav/{v}/grounding/description     JSON DescriptionMessage (operator's target description)
    sgnav/{v}/grounding/target          JSON GroundingMessage (boxes and z_t for one frame)
    sgnav/{v}/sim/reset                 queryable: JSON ResetRequest -> JSON EpisodeEvent
    sgnav/alive/grounding/{instance}    liveliness token of a grounding service
    sgnav/alive/sim/{v}                 liveliness token of a simulator
    sgnav/alive/control/{v}             liveliness token of a control client

The grounded target control state z_t (paper section 3.2.5) is
``[chi, x, y, w, h, rho, q, eta]``: validity, normalised centre, normalised width and height,
normalised area, confidence and normalised cache age.
"""

from __future__ import annotations

import base64
import json
import math
import struct
from typing import Annotated, Any, Literal, TypeVar

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator

from services.errors import ContractError, InputError
from services.images import MAX_IMAGE_PIXELS
from services.images import check_size as check_image_size
from services.images import decode_rgb8 as decode_image_rgb8
from services.images import probe as probe_image
from services.target_state import NULL_TARGET_STATE, Z_DIM, Z_FIELDS, null_target_state  # noqa: F401

# --------------------------------------------------------------------------- key expressions
ROOT = "sgnav"
VEHICLE_ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
DEFAULT_VEHICLE = "asv0"
#: Ids that name a namespace of ``sgnav/`` itself, so never a vehicle: ``sgnav/alive/...`` holds the
#: liveliness tokens, and a vehicle called ``alive`` would share its keys (``reset_key('alive')`` is
#: ``sim_liveliness_key('reset')``).
RESERVED_VEHICLE_IDS: frozenset[str] = frozenset({"alive"})


def check_vehicle_id(vehicle: str) -> str:
    """``vehicle`` if it is a valid, unreserved vehicle id (pydantic validator form: raises ValueError)."""
    if vehicle in RESERVED_VEHICLE_IDS:
        raise ValueError(
            f"vehicle id {vehicle!r} is reserved (sgnav/{vehicle}/ is not a vehicle's namespace)"
        )
    return vehicle


#: A vehicle id in messages and configs: the pattern, and not reserved.
VehicleId = Annotated[str, Field(pattern=VEHICLE_ID_PATTERN), AfterValidator(check_vehicle_id)]


def _vehicle(vehicle: str) -> str:
    import re

    if not re.fullmatch(VEHICLE_ID_PATTERN, vehicle or ""):
        raise ContractError(
            f"vehicle id {vehicle!r} is invalid: use 1-64 letters, digits, '_' or '-' (e.g. 'asv0')"
        )
    try:
        return check_vehicle_id(vehicle)
    except ValueError as error:
        raise ContractError(str(error)) from None


def camera_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/camera/image_raw"


def state_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/state"


def command_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/cmd_vel"


def episode_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/episode"


def description_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/grounding/description"


def grounding_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/grounding/target"


def reset_key(vehicle: str) -> str:
    return f"{ROOT}/{_vehicle(vehicle)}/sim/reset"


#: Wildcards a grounding service subscribes to, for every vehicle on the bus.
CAMERA_WILDCARD = f"{ROOT}/*/camera/image_raw"
DESCRIPTION_WILDCARD = f"{ROOT}/*/grounding/description"

LIVELINESS_GROUNDING_WILDCARD = f"{ROOT}/alive/grounding/*"


def grounding_liveliness_key(instance: str) -> str:
    return f"{ROOT}/alive/grounding/{_vehicle(instance)}"


def sim_liveliness_key(vehicle: str) -> str:
    return f"{ROOT}/alive/sim/{_vehicle(vehicle)}"


def control_liveliness_key(vehicle: str) -> str:
    return f"{ROOT}/alive/control/{_vehicle(vehicle)}"


def vehicle_from_key(key: str) -> str:
    """The vehicle id in a ``sgnav/{v}/...`` key expression."""
    parts = str(key).split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ContractError(f"key {key!r} is not an SGNav vehicle key (expected '{ROOT}/<vehicle>/...')")
    return _vehicle(parts[1])


# --------------------------------------------------------------------------- messages
Box = Annotated[list[float], Field(min_length=4, max_length=4, description="[x1, y1, x2, y2]")]
UnitFloat = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]


class _Message(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=False)


class FrameHeader(_Message):
    """Header of one camera frame. ``stamp_s`` is simulation (or vehicle) time in seconds."""

    vehicle: VehicleId
    seq: int = Field(ge=0)
    stamp_s: float = Field(allow_inf_nan=False)
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    encoding: Literal["rgb8", "jpeg"] = "rgb8"
    frame_id: str = "camera"


class VehicleState(_Message):
    """Vehicle state in the east-north frame (metres, radians, m/s, rad/s)."""

    vehicle: VehicleId
    seq: int = Field(ge=0)
    stamp_s: float = Field(allow_inf_nan=False)
    east_m: float
    north_m: float
    heading_rad: float
    surge_mps: float
    sway_mps: float
    yaw_rate_rps: float
    o_env: list[float] = Field(description="The policy's environment observation, exactly as in training")
    episode_step: int = Field(ge=0, default=0)
    done: bool = False

    @classmethod
    def of_env(cls, env: Any, vehicle: str, seq: int, episode_step: int, done: bool = False) -> VehicleState:
        """The state of a simulator environment (``sim_service.env.HarbourEnv``: its ``dynamics.state``
        and ``o_env()``), as the simulator service publishes it and recordings log it."""
        s = env.dynamics.state
        return cls(
            vehicle=vehicle,
            seq=seq,
            stamp_s=s.time_s,
            east_m=s.east_m,
            north_m=s.north_m,
            heading_rad=s.heading_rad,
            surge_mps=s.surge_mps,
            sway_mps=s.sway_mps,
            yaw_rate_rps=s.yaw_rate_rps,
            o_env=[float(v) for v in env.o_env()],
            episode_step=episode_step,
            done=done,
        )


class Command(_Message):
    """Normalised action ``u_t = [delta, v_cmd]``: yaw-rate and forward-speed commands in [-1, 1]."""

    vehicle: VehicleId
    seq: int = Field(ge=0, description="Sequence of the state this command answers")
    delta: UnitFloat
    v_cmd: UnitFloat
    source: str = "policy"


class EpisodeEvent(_Message):
    """Episode start or end, published by the simulator."""

    vehicle: VehicleId
    event: Literal["reset", "done"]
    task: int | None = None
    layout: str | None = None
    seed: int | None = None
    description: str | None = None
    step: int = 0
    outcome: str | None = None
    info: dict = Field(default_factory=dict)


class ResetRequest(_Message):
    """Ask a simulator to start a new episode."""

    task: int | None = Field(default=None, ge=1, le=3)
    layout: str | None = None
    distractors: str | None = None
    seed: int | None = Field(default=None, ge=0)
    description: str | None = None


class DescriptionMessage(_Message):
    """The operator's target description for one vehicle."""

    vehicle: VehicleId
    description: str = Field(min_length=1, max_length=2000)


class TargetOut(_Message):
    box: Box
    box_norm: Box | None = None
    score: float
    phrase: str


class CandidateOut(_Message):
    box: Box
    box_norm: Box | None = None
    phrase: str
    det_score: float
    similarity: float | None = None
    rejected_by: str | None = Field(
        default=None, description="None if kept; else 'geometry', 'attribute', 'conflict', 'semantic', 'size'"
    )


class PromptsOut(_Message):
    positive: list[str]
    negative: list[str]


class ImageSize(_Message):
    width: int
    height: int


class GroundingResult(_Message):
    """One grounded frame: the object ``sgnav ground --json`` prints and ``POST /ground`` returns."""

    description: str
    target: TargetOut | None
    z_t: Annotated[list[float], Field(min_length=Z_DIM, max_length=Z_DIM)]
    candidates: list[CandidateOut]
    prompts: PromptsOut
    timings_ms: dict[str, float]
    image: ImageSize
    session: str | None = None
    backend: str = "lite"

    @field_validator("z_t")
    @classmethod
    def _finite(cls, value: list[float]) -> list[float]:
        if not all(math.isfinite(v) for v in value):
            raise ValueError("z_t must be finite")
        return value


class GroundingMessage(_Message):
    """A grounding result on the bus, tied to the frame it came from."""

    vehicle: VehicleId
    frame_seq: int
    frame_stamp_s: float
    result: GroundingResult


# --------------------------------------------------------------------------- codecs
MessageT = TypeVar("MessageT", bound=BaseModel)


def encode_message(message: BaseModel) -> bytes:
    """JSON bytes of a message (UTF-8)."""
    return message.model_dump_json().encode("utf-8")


def decode_message(model: type[MessageT], payload: bytes | bytearray | memoryview | str) -> MessageT:
    """Parse and validate a JSON message; ``ContractError`` names the bad field."""
    try:
        return model.model_validate_json(bytes(payload) if not isinstance(payload, str) else payload)
    except ValidationError as error:
        first = error.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "<root>"
        raise ContractError(f"{model.__name__}: field '{field}': {first['msg']}") from None


FRAME_MAGIC = b"SGF1"
_FRAME_PREFIX = struct.Struct("<4sI")  # magic, header length
#: Largest frame header (its JSON); a real one is about 120 bytes.
MAX_FRAME_HEADER_BYTES = 4096
#: Largest frame payload: a raw rgb8 frame of the largest image (``services.images.MAX_IMAGE_PIXELS``)
#: plus its header. A ``jpeg`` frame's file is held to ``services.images.MAX_IMAGE_FILE_BYTES`` as well.
MAX_FRAME_BYTES = MAX_IMAGE_PIXELS * 3 + _FRAME_PREFIX.size + MAX_FRAME_HEADER_BYTES


def encode_frame(header: FrameHeader, image: np.ndarray, jpeg_quality: int = 90) -> bytes:
    """Binary frame: ``b'SGF1' | uint32 header length | header JSON | pixels``.

    ``rgb8`` pixels are row-major HxWx3 uint8; ``jpeg`` pixels are a JPEG file.
    """
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
        raise ContractError(f"frame must be HxWx3 uint8 RGB, got {image.dtype} {image.shape}")
    if (image.shape[1], image.shape[0]) != (header.width, header.height):
        raise ContractError(
            f"frame is {image.shape[1]}x{image.shape[0]} but header says {header.width}x{header.height}"
        )
    if header.encoding == "jpeg":
        import cv2

        ok, buffer = cv2.imencode(
            ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [int(cv2.IMWRITE_JPEG_QUALITY), int(jpeg_quality)]
        )
        if not ok:
            raise ContractError("JPEG encoding failed")
        pixels = buffer.tobytes()
    else:
        pixels = image.tobytes()
    head = header.model_dump_json().encode("utf-8")
    return _FRAME_PREFIX.pack(FRAME_MAGIC, len(head)) + head + pixels


def decode_frame_header(payload: bytes | bytearray | memoryview) -> tuple[FrameHeader, bytes]:
    """The validated header of a frame and its still-encoded pixel bytes; nothing is decoded.

    Checks everything that can be checked without decoding: the magic, the header's length and fields,
    the declared size against ``services.images.MAX_IMAGE_PIXELS``/``MAX_IMAGE_SIDE``, the payload
    against :data:`MAX_FRAME_BYTES`, the byte count of an ``rgb8`` frame, and, for a ``jpeg`` frame,
    that the JPEG's own header (SOF) declares the frame header's size.

    Raises:
        ContractError: anything wrong, named.
    """
    data = bytes(payload)
    if len(data) < _FRAME_PREFIX.size or data[:4] != FRAME_MAGIC:
        raise ContractError("frame payload does not start with the SGF1 header")
    if len(data) > MAX_FRAME_BYTES:
        raise ContractError(f"frame payload is {len(data)} bytes; the limit is {MAX_FRAME_BYTES}")
    _, head_len = _FRAME_PREFIX.unpack_from(data)
    start = _FRAME_PREFIX.size
    if head_len > MAX_FRAME_HEADER_BYTES or start + head_len > len(data):
        raise ContractError(
            f"frame header length {head_len} is beyond the payload ({len(data)} bytes) or the "
            f"{MAX_FRAME_HEADER_BYTES}-byte limit"
        )
    header = decode_message(FrameHeader, data[start : start + head_len])
    pixels = data[start + head_len :]
    try:
        check_image_size(header.width, header.height, source="frame")
        if header.encoding == "jpeg":
            probed = probe_image(pixels, source="jpeg frame")
            if probed.kind != "jpeg":
                raise ContractError(f"a 'jpeg' frame carries a {probed.kind.upper()} file")
            if (probed.width, probed.height) != (header.width, header.height):
                raise ContractError(
                    f"the JPEG header says {probed.width}x{probed.height} but the frame header says "
                    f"{header.width}x{header.height}"
                )
    except ContractError:
        raise
    except InputError as error:
        raise ContractError(str(error)) from None
    if header.encoding == "rgb8":
        expected = header.width * header.height * 3
        if len(pixels) != expected:
            raise ContractError(f"rgb8 frame has {len(pixels)} bytes, header implies {expected}")
    return header, pixels


def decode_frame(payload: bytes | bytearray | memoryview) -> tuple[FrameHeader, np.ndarray]:
    """Inverse of :func:`encode_frame`; returns the header and an HxWx3 uint8 RGB array.

    Every size is checked before decoding (:func:`decode_frame_header`); a JPEG that still fails to
    decode, or decodes to another size, is a ``ContractError`` too (never a ``cv2.error``).
    """
    header, pixels = decode_frame_header(payload)
    if header.encoding == "jpeg":
        try:
            return header, decode_image_rgb8(pixels, source="jpeg frame")
        except InputError as error:
            raise ContractError(str(error)) from None
    return header, np.frombuffer(pixels, np.uint8).reshape(header.height, header.width, 3)


def image_to_b64_png(image: np.ndarray) -> str:
    """Base64 PNG of an RGB image, for JSON requests to ``POST /ground``."""
    import cv2

    ok, buffer = cv2.imencode(".png", cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ContractError("PNG encoding failed")
    return base64.b64encode(buffer.tobytes()).decode("ascii")


def dumps(obj: object) -> bytes:
    """Compact JSON bytes for plain data."""
    return json.dumps(obj, separators=(",", ":")).encode("utf-8")
