"""The wire contract itself (services/contract.py): key expressions, message codecs, the frame codec.

Every refusal is a ``ContractError`` (an ``InputError``) whose message names what was wrong.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable

import numpy as np
import pytest

from services import contract as c
from services.errors import ContractError, InputError

# --------------------------------------------------------------------------- keys
VEHICLE_KEYS: dict[str, Callable[[str], str]] = {
    "camera": c.camera_key,
    "state": c.state_key,
    "command": c.command_key,
    "episode": c.episode_key,
    "description": c.description_key,
    "grounding": c.grounding_key,
    "reset": c.reset_key,
}
LIVELINESS_KEYS: dict[str, Callable[[str], str]] = {
    "grounding_liveliness": c.grounding_liveliness_key,
    "sim_liveliness": c.sim_liveliness_key,
    "control_liveliness": c.control_liveliness_key,
}
ALL_KEYS = {**VEHICLE_KEYS, **LIVELINESS_KEYS}
VALID_IDS = ["asv0", "a", "A_b-9", "x" * 64]
INVALID_IDS = {
    "empty": "",
    "too long": "x" * 65,
    "slash": "asv/0",
    "wildcard": "*",
    "double wildcard": "**",
    "space": "asv 0",
    "dot": "asv.0",
    "non-ascii": "asvä",
    "trailing newline": "asv0\n",
    "dollar": "asv$0",
}


def test_keys_follow_the_documented_layout() -> None:
    assert c.camera_key("asv0") == "sgnav/asv0/camera/image_raw"
    assert c.state_key("asv0") == "sgnav/asv0/state"
    assert c.command_key("asv0") == "sgnav/asv0/cmd_vel"
    assert c.episode_key("asv0") == "sgnav/asv0/episode"
    assert c.description_key("asv0") == "sgnav/asv0/grounding/description"
    assert c.grounding_key("asv0") == "sgnav/asv0/grounding/target"
    assert c.reset_key("asv0") == "sgnav/asv0/sim/reset"
    assert c.grounding_liveliness_key("g1") == "sgnav/alive/grounding/g1"
    assert c.sim_liveliness_key("asv0") == "sgnav/alive/sim/asv0"
    assert c.control_liveliness_key("asv0") == "sgnav/alive/control/asv0"


@pytest.mark.parametrize("name", sorted(ALL_KEYS))
@pytest.mark.parametrize("vehicle", VALID_IDS)
def test_every_key_function_accepts_valid_ids(name: str, vehicle: str) -> None:
    key = ALL_KEYS[name](vehicle)
    assert key.startswith("sgnav/") and key.split("/").count(vehicle) >= 1


@pytest.mark.parametrize("name", sorted(ALL_KEYS))
@pytest.mark.parametrize("why", sorted(INVALID_IDS))
def test_every_key_function_refuses_invalid_ids(name: str, why: str) -> None:
    vehicle = INVALID_IDS[why]
    with pytest.raises(ContractError, match="vehicle id .* is invalid") as caught:
        ALL_KEYS[name](vehicle)
    assert repr(vehicle) in str(caught.value)  # the message names the offending id
    assert isinstance(caught.value, InputError)


@pytest.mark.parametrize("name", sorted(ALL_KEYS))
def test_every_key_function_refuses_a_missing_id(name: str) -> None:
    with pytest.raises(ContractError, match="vehicle id None is invalid"):
        ALL_KEYS[name](None)  # type: ignore[arg-type]


def test_wildcards_match_every_vehicle_key_of_their_kind() -> None:
    assert c.CAMERA_WILDCARD.replace("*", "asv7") == c.camera_key("asv7")
    assert c.DESCRIPTION_WILDCARD.replace("*", "asv7") == c.description_key("asv7")
    assert c.LIVELINESS_GROUNDING_WILDCARD.replace("*", "g2") == c.grounding_liveliness_key("g2")


@pytest.mark.parametrize("name", sorted(VEHICLE_KEYS))
@pytest.mark.parametrize("vehicle", VALID_IDS)
def test_vehicle_from_key_inverts_every_vehicle_key(name: str, vehicle: str) -> None:
    assert c.vehicle_from_key(VEHICLE_KEYS[name](vehicle)) == vehicle


@pytest.mark.parametrize(
    ("key", "message"),
    [
        ("", "not an SGNav vehicle key"),
        ("sgnav", "not an SGNav vehicle key"),
        ("sgnav/asv0", "not an SGNav vehicle key"),
        ("other/asv0/state", "not an SGNav vehicle key"),
        ("SGNAV/asv0/state", "not an SGNav vehicle key"),
        ("sgnav//state", "vehicle id '' is invalid"),
        ("sgnav/a b/state", "vehicle id 'a b' is invalid"),
        ("sgnav/" + "x" * 65 + "/state", "is invalid"),
    ],
)
def test_vehicle_from_key_refuses_other_keys(key: str, message: str) -> None:
    with pytest.raises(ContractError, match=message):
        c.vehicle_from_key(key)


def test_no_vehicle_key_collides_with_a_liveliness_key() -> None:
    for make_key in VEHICLE_KEYS.values():
        with pytest.raises(ContractError, match="reserved"):
            make_key("alive")
    vehicle_keys = {f(v) for f in VEHICLE_KEYS.values() for v in ("asv0", "reset", "state")}
    liveliness_keys = {f(v) for f in LIVELINESS_KEYS.values() for v in ("reset", "asv0", "state")}
    assert not vehicle_keys & liveliness_keys


def test_reserved_vehicle_id_refused_in_messages_and_configs() -> None:
    from pydantic import ValidationError

    from control_client.config import ControlConfig

    with pytest.raises(ValidationError, match="reserved"):
        c.DescriptionMessage(vehicle="alive", description="the red buoy")
    with pytest.raises(ValidationError, match="reserved"):
        ControlConfig(description="the red buoy", vehicle="alive")
    with pytest.raises(ContractError, match="reserved"):
        c.vehicle_from_key("sgnav/alive/sim/asv0")


# --------------------------------------------------------------------------- messages
def _result() -> c.GroundingResult:
    return c.GroundingResult(
        description="the yellow patrol boat",
        target=c.TargetOut(
            box=[10.0, 20.0, 50.0, 60.0], box_norm=[0.1, 0.2, 0.5, 0.6], score=0.9, phrase="boat"
        ),
        z_t=[1.0, 0.3, 0.4, 0.4, 0.4, 0.16, 0.9, 0.0],
        candidates=[
            c.CandidateOut(box=[10.0, 20.0, 50.0, 60.0], phrase="boat", det_score=0.8, similarity=0.3),
            c.CandidateOut(box=[0.0, 0.0, 5.0, 5.0], phrase="buoy", det_score=0.4, rejected_by="geometry"),
        ],
        prompts=c.PromptsOut(positive=["yellow patrol boat"], negative=["red buoy"]),
        timings_ms={"detect": 3.5, "total": 7.0},
        image=c.ImageSize(width=320, height=240),
        session="asv0",
    )


MESSAGES: dict[str, c.BaseModel] = {
    "FrameHeader": c.FrameHeader(vehicle="asv0", seq=3, stamp_s=0.3, width=4, height=2, encoding="jpeg"),
    "VehicleState": c.VehicleState(
        vehicle="asv0",
        seq=7,
        stamp_s=0.7,
        east_m=1.5,
        north_m=-2.0,
        heading_rad=0.25,
        surge_mps=1.0,
        sway_mps=0.0,
        yaw_rate_rps=-0.1,
        o_env=[0.1, 0.2, 0.3],
        episode_step=7,
        done=True,
    ),
    "Command": c.Command(vehicle="asv0", seq=7, delta=-1.0, v_cmd=0.5, source="safe_stop"),
    "EpisodeEvent": c.EpisodeEvent(
        vehicle="asv0", event="done", task=2, layout="B", seed=5, step=170, outcome="success", info={"a": 1}
    ),
    "ResetRequest": c.ResetRequest(task=3, layout="C", distractors="all", seed=9, description="the boat"),
    "DescriptionMessage": c.DescriptionMessage(vehicle="asv0", description="Go to the magenta target point."),
    "TargetOut": _result().target,
    "CandidateOut": _result().candidates[1],
    "PromptsOut": _result().prompts,
    "ImageSize": c.ImageSize(width=320, height=240),
    "GroundingResult": _result(),
    "GroundingMessage": c.GroundingMessage(vehicle="asv0", frame_seq=12, frame_stamp_s=1.2, result=_result()),
    "GroundingResult without target": _result().model_copy(update={"target": None, "candidates": []}),
}


@pytest.mark.parametrize("name", sorted(MESSAGES))
def test_every_message_round_trips(name: str) -> None:
    message = MESSAGES[name]
    payload = c.encode_message(message)
    assert isinstance(payload, bytes) and json.loads(payload)  # UTF-8 JSON
    for form in (payload, bytearray(payload), memoryview(payload), payload.decode("utf-8")):
        assert c.decode_message(type(message), form) == message


def test_every_message_type_of_the_contract_is_covered() -> None:
    models = {
        name
        for name, value in vars(c).items()
        if isinstance(value, type) and issubclass(value, c._Message) and value is not c._Message
    }
    assert models <= {type(m).__name__ for m in MESSAGES.values()}


def _command(**fields: object) -> bytes:
    base: dict[str, object] = {"vehicle": "asv0", "seq": 1, "delta": 0.0, "v_cmd": 0.0}
    base.update(fields)
    return json.dumps({k: v for k, v in base.items() if v is not ...}).encode()


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        (_command(version=2), "version"),  # a field of another contract version: refused, not ignored
        (_command(schema="sgnav/v2"), "schema"),
        (_command(seq=...), "seq"),  # missing
        (_command(seq=-1), "seq"),
        (_command(seq="one"), "seq"),
        (_command(delta=1.5), "delta"),  # out of [-1, 1]
        (_command(v_cmd=-2), "v_cmd"),
        (_command(vehicle="asv/0"), "vehicle"),
        (_command(vehicle="asv0\n"), "vehicle"),
        (b'{"vehicle": "asv0", "seq": 1, "delta": NaN, "v_cmd": 0}', "delta"),
        (b'{"vehicle": "asv0", "seq": 1, "delta": Infinity, "v_cmd": 0}', "delta"),
    ],
)
def test_decode_message_names_the_bad_field(payload: bytes, field: str) -> None:
    with pytest.raises(ContractError, match=f"Command: field '{field}'"):
        c.decode_message(c.Command, payload)


@pytest.mark.parametrize(
    "payload",
    [b"", b"not json", b"\xff\xfe\x00", b"[1, 2]", b'"a string"', b"null", b'{"vehicle": "asv0"'],
)
def test_decode_message_refuses_what_is_not_a_json_object(payload: bytes) -> None:
    with pytest.raises(ContractError, match="Command: field '<root>'"):
        c.decode_message(c.Command, payload)


def test_decode_message_refuses_unknown_event_kinds_and_bad_nested_fields() -> None:
    event = json.dumps({"vehicle": "asv0", "event": "pause"}).encode()
    with pytest.raises(ContractError, match="EpisodeEvent: field 'event'"):
        c.decode_message(c.EpisodeEvent, event)
    result = json.loads(c.encode_message(_result()))
    result["target"]["box"] = [1.0, 2.0, 3.0]
    with pytest.raises(ContractError, match="GroundingResult: field 'target.box'"):
        c.decode_message(c.GroundingResult, json.dumps(result))
    result = json.loads(c.encode_message(_result()))
    result["z_t"] = result["z_t"][:-1]
    with pytest.raises(ContractError, match="GroundingResult: field 'z_t'"):
        c.decode_message(c.GroundingResult, json.dumps(result))
    result["z_t"] = [1.0, 0.5, 0.5, 0.1, 0.1, 0.01, 0.9, 12345.0]
    overflow = json.dumps(result).replace("12345.0", "1e400")  # parses as inf
    with pytest.raises(ContractError, match="GroundingResult: field 'z_t'"):
        c.decode_message(c.GroundingResult, overflow)


def test_description_length_is_bounded() -> None:
    for description in ("", "x" * 2001):
        payload = json.dumps({"vehicle": "asv0", "description": description})
        with pytest.raises(ContractError, match="DescriptionMessage: field 'description'"):
            c.decode_message(c.DescriptionMessage, payload)
    assert c.decode_message(c.DescriptionMessage, json.dumps({"vehicle": "asv0", "description": "x" * 2000}))


# --------------------------------------------------------------------------- frames
def _image(width: int = 8, height: int = 6) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)


def _header(width: int = 8, height: int = 6, **fields: object) -> c.FrameHeader:
    return c.FrameHeader(vehicle="asv0", seq=1, stamp_s=0.1, width=width, height=height, **fields)


def _frame(head: bytes | dict, pixels: bytes, magic: bytes = c.FRAME_MAGIC) -> bytes:
    """A frame assembled by hand (to break one part of it)."""
    if isinstance(head, dict):
        head = json.dumps(head).encode()
    return struct.pack("<4sI", magic, len(head)) + head + pixels


def test_rgb8_frame_round_trips_exactly() -> None:
    image = _image()
    payload = c.encode_frame(_header(), image)
    assert payload[:4] == b"SGF1"
    for form in (payload, bytearray(payload), memoryview(payload)):
        header, decoded = c.decode_frame(form)
        assert header == _header() and decoded.dtype == np.uint8 and np.array_equal(decoded, image)


def test_jpeg_frame_round_trips_within_jpeg_loss() -> None:
    image = np.full((48, 64, 3), (200, 40, 90), dtype=np.uint8)
    header, decoded = c.decode_frame(c.encode_frame(_header(64, 48, encoding="jpeg"), image, jpeg_quality=95))
    assert header.encoding == "jpeg" and decoded.shape == image.shape
    assert np.abs(decoded.astype(int) - image.astype(int)).max() <= 8  # RGB order kept, not BGR


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((6, 8), dtype=np.uint8), "HxWx3 uint8"),
        (np.zeros((6, 8, 4), dtype=np.uint8), "HxWx3 uint8"),
        (np.zeros((6, 8, 3), dtype=np.float32), "HxWx3 uint8"),
        (np.zeros((6, 9, 3), dtype=np.uint8), "9x6 but header says 8x6"),
        (np.zeros((8, 6, 3), dtype=np.uint8), "6x8 but header says 8x6"),
    ],
)
def test_encode_frame_refuses_an_image_that_is_not_the_headers(image: np.ndarray, message: str) -> None:
    with pytest.raises(ContractError, match=message):
        c.encode_frame(_header(), image)


@pytest.mark.parametrize("delta", [-1, 1, -48])
def test_rgb8_payload_of_the_wrong_size_is_refused(delta: int) -> None:
    payload = c.encode_frame(_header(), _image())
    broken = payload[:delta] if delta < 0 else payload + b"\x00" * delta
    with pytest.raises(ContractError, match=r"rgb8 frame has \d+ bytes, header implies 144"):
        c.decode_frame(broken)


def test_header_declaring_another_size_than_its_pixels_is_refused() -> None:
    head = _header(4, 4).model_dump()
    with pytest.raises(ContractError, match="header implies 48"):
        c.decode_frame(_frame(head, _image().tobytes()))  # 8x6 pixels under a 4x4 header


@pytest.mark.parametrize(
    "payload",
    [b"", b"SG", b"SGF1", b"SGF1\x10\x00\x00"],
    ids=["empty", "part of the magic", "no header length", "short header length"],
)
def test_payload_shorter_than_the_prefix_is_refused(payload: bytes) -> None:
    with pytest.raises(ContractError, match="SGF1"):
        c.decode_frame(payload)


@pytest.mark.parametrize("magic", [b"SGF2", b"SGF0", b"XXXX", b"sgf1", b"\x00\x00\x00\x00"])
def test_unknown_magic_or_frame_version_is_refused(magic: bytes) -> None:
    payload = c.encode_frame(_header(), _image())
    with pytest.raises(ContractError, match="does not start with the SGF1 header"):
        c.decode_frame(magic + payload[4:])


def test_truncated_header_is_refused() -> None:
    payload = c.encode_frame(_header(), _image())
    (head_len,) = struct.unpack_from("<I", payload, 4)
    with pytest.raises(ContractError, match="FrameHeader|header length"):
        c.decode_frame(payload[: 8 + head_len // 2])  # cut inside the header JSON


def test_header_length_beyond_the_payload_is_refused() -> None:
    payload = c.encode_frame(_header(), _image())
    (head_len,) = struct.unpack_from("<I", payload, 4)
    lying = payload[:4] + struct.pack("<I", len(payload)) + payload[8:]
    with pytest.raises(ContractError, match=f"header length {len(payload)} is beyond the payload"):
        c.decode_frame(lying)
    assert head_len < len(payload)


def test_oversize_header_length_is_refused_before_parsing() -> None:
    head = json.dumps(_header().model_dump()).encode()
    padded = head + b" " * (c.MAX_FRAME_HEADER_BYTES + 1 - len(head))  # valid JSON, too long
    with pytest.raises(ContractError, match=f"{c.MAX_FRAME_HEADER_BYTES}-byte limit"):
        c.decode_frame(_frame(padded, _image().tobytes()))


def test_oversize_payload_is_refused() -> None:
    header = _header(1, 1)
    payload = c.encode_frame(header, np.zeros((1, 1, 3), dtype=np.uint8))
    oversize = payload + bytes(c.MAX_FRAME_BYTES + 1 - len(payload))
    with pytest.raises(ContractError, match=f"{len(oversize)} bytes; the limit is {c.MAX_FRAME_BYTES}"):
        c.decode_frame(oversize)


def test_header_declaring_more_pixels_than_the_limit_is_refused_before_decoding() -> None:
    head = _header(1, 1).model_dump() | {"width": 8192, "height": 8192}
    with pytest.raises(ContractError, match="8192x8192"):
        c.decode_frame(_frame(head, b"\x00" * 3))


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"encoding": "png"}, "encoding"),  # unknown encoding
        ({"encoding": "bgr8"}, "encoding"),
        ({"width": 0}, "width"),
        ({"height": -1}, "height"),
        ({"width": 8193}, "width"),
        ({"vehicle": "a/b"}, "vehicle"),
        ({"seq": -1}, "seq"),
        ({"version": 2}, "version"),
    ],
)
def test_bad_header_fields_are_named(fields: dict, field: str) -> None:
    head = _header().model_dump() | fields
    with pytest.raises(ContractError, match=f"FrameHeader: field '{field}'"):
        c.decode_frame(_frame(head, _image().tobytes()))


def test_header_that_is_not_json_is_refused() -> None:
    with pytest.raises(ContractError, match="FrameHeader: field '<root>'"):
        c.decode_frame(_frame(b"\xff not json", _image().tobytes()))


def test_jpeg_frame_with_other_bytes_is_refused() -> None:
    head = _header(encoding="jpeg").model_dump()
    for pixels in (b"", b"not a jpeg at all", _image().tobytes()):
        with pytest.raises(ContractError, match="(?i)jpeg"):
            c.decode_frame(_frame(head, pixels))


def test_jpeg_frame_whose_file_is_another_size_is_refused() -> None:
    payload = c.encode_frame(_header(16, 8, encoding="jpeg"), np.zeros((8, 16, 3), dtype=np.uint8))
    _, pixels = payload[:8], payload[8 + struct.unpack_from("<I", payload, 4)[0] :]
    head = _header(8, 16, encoding="jpeg").model_dump()
    with pytest.raises(ContractError, match="(?i)jpeg.*(16x8|size)"):
        c.decode_frame(_frame(head, pixels))


def test_truncated_jpeg_is_refused() -> None:
    payload = c.encode_frame(_header(64, 48, encoding="jpeg"), _image(64, 48))
    with pytest.raises(ContractError, match="(?i)jpeg"):
        c.decode_frame(payload[: len(payload) - 200])


# --------------------------------------------------------------------------- helpers
def test_png_b64_and_dumps() -> None:
    import base64

    import cv2

    image = _image()
    png = base64.b64decode(c.image_to_b64_png(image))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert np.array_equal(
        cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), 1), cv2.COLOR_BGR2RGB), image
    )
    assert c.dumps({"a": [1, 2], "b": None}) == b'{"a":[1,2],"b":null}'
