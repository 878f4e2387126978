"""Hostile images and frames against the one decoder (``services.images``) and the frame codec.

Crafted headers (a 16x16 JPEG whose SOF declares 65500x65500, a PNG declaring 20000x20000) are refused
from their header by every entry point (shared decoder, Zenoh frame codec, HTTP decoder, CLI) before a
pixel is decoded; property-based fuzzing (hypothesis, bounded) checks that no byte string makes a decoder
raise anything but the project's input errors.
"""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from grounding_service import cli
from grounding_service.pipeline import prepare_image
from grounding_service.server.errors import PayloadTooLargeError, RequestInputError, UnsupportedMediaTypeError
from grounding_service.server.images import decode_image as http_decode
from grounding_service.server.settings import LimitsConfig
from services import images
from services.contract import (
    FRAME_MAGIC,
    MAX_FRAME_BYTES,
    FrameHeader,
    decode_frame,
    decode_frame_header,
    encode_frame,
)
from services.errors import ContractError, InputError
from tests.test_server_support import png_bomb

#: Bounded fuzzing: .ci/run runs the whole suite; these stay well under a few seconds each.
FUZZ = settings(max_examples=150, deadline=None, database=None, suppress_health_check=list(HealthCheck))


def jpeg_bomb(width: int = 65500, height: int = 65500) -> bytes:
    """A real 16x16 JPEG whose start-of-frame segment is rewritten to declare ``width`` x ``height``."""
    ok, buffer = cv2.imencode(".jpg", np.full((16, 16, 3), 127, np.uint8))
    assert ok
    data = bytearray(buffer.tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", height, width)
    return bytes(data)


def frame_payload(header: FrameHeader, pixels: bytes) -> bytes:
    head = header.model_dump_json().encode()
    return struct.pack("<4sI", FRAME_MAGIC, len(head)) + head + pixels


def jpeg_frame(pixels: bytes, width: int = 16, height: int = 16) -> bytes:
    header = FrameHeader(vehicle="asv0", seq=1, stamp_s=0.0, width=width, height=height, encoding="jpeg")
    return frame_payload(header, pixels)


# --------------------------------------------------------------------------- crafted headers
def test_the_jpeg_bomb_is_refused_from_its_header_everywhere(tmp_path):
    bomb = jpeg_bomb()
    assert len(bomb) < 1000
    with pytest.raises(images.ImageTooLargeError, match="65500x65500"):
        images.probe(bomb)
    with pytest.raises(ContractError, match="65500x65500"):
        decode_frame(jpeg_frame(bomb))  # the frame header's 16x16 does not fool it
    with pytest.raises(ContractError, match="65500x65500"):
        decode_frame(jpeg_frame(bomb, 4096, 4096))
    with pytest.raises(PayloadTooLargeError, match="65500x65500"):
        http_decode(bomb, LimitsConfig(), "image")
    path = tmp_path / "bomb.jpg"
    path.write_bytes(bomb)
    with pytest.raises(images.ImageTooLargeError, match="65500x65500"):
        cli.decode_image(path)


def test_a_jpeg_lying_within_the_limits_must_match_its_frame_header():
    lying = jpeg_bomb(640, 480)  # 16x16 of data, SOF says 640x480: within limits, but not what the frame says
    with pytest.raises(ContractError, match="640x480 but the frame header says 16x16"):
        decode_frame(jpeg_frame(lying))


def test_the_png_bomb_is_refused_from_its_header_everywhere(tmp_path):
    bomb = png_bomb(20000, 20000)
    with pytest.raises(images.ImageTooLargeError, match="20000x20000"):
        images.decode(bomb)
    with pytest.raises(PayloadTooLargeError, match="20000x20000"):
        http_decode(bomb, LimitsConfig(), "image", rgb8=True)
    path = tmp_path / "bomb.png"
    path.write_bytes(bomb)
    with pytest.raises(images.ImageTooLargeError, match="20000x20000"):
        cli.decode_image(path)
    # A 'jpeg' frame carrying a PNG is refused by kind, whatever its size.
    with pytest.raises(ContractError, match="PNG"):
        decode_frame(jpeg_frame(png_bomb(16, 16)))


def test_one_limit_with_one_name_everywhere():
    from grounding_service.server import settings as server_settings

    assert server_settings.MAX_IMAGE_PIXELS is images.MAX_IMAGE_PIXELS == 4096 * 4096
    assert LimitsConfig().max_image_pixels == images.MAX_IMAGE_PIXELS
    assert not hasattr(cli, "MAX_IMAGE_PIXELS")
    header = FrameHeader(vehicle="a", seq=0, stamp_s=0.0, width=8192, height=8192)  # side ok, pixels not
    with pytest.raises(ContractError, match="8192x8192"):
        decode_frame_header(frame_payload(header, b""))
    with pytest.raises(ValueError, match="max_image_pixels"):
        LimitsConfig(max_image_pixels=images.MAX_IMAGE_PIXELS + 1)


def test_a_decoded_size_other_than_the_header_is_refused():
    ok, buffer = cv2.imencode(".png", np.zeros((10, 12, 3), np.uint8))
    data = bytearray(buffer.tobytes())
    data[16:24] = struct.pack(">II", 13, 10)  # IHDR rewritten (CRC now wrong: libpng refuses it)
    with pytest.raises(InputError):
        images.decode(bytes(data))


def test_rgb8_decoding_is_the_grounders_conversion_at_a_third_of_the_memory():
    rng = np.random.default_rng(3)
    for array in (
        rng.integers(0, 255, (30, 40, 4), dtype=np.uint8),
        rng.integers(0, 255, (30, 40), dtype=np.uint8),
        rng.integers(0, 255, (30, 40, 3), dtype=np.uint8),
    ):
        ok, buffer = cv2.imencode(".png", array)
        data = buffer.tobytes()
        assert ok and np.array_equal(images.decode_rgb8(data), prepare_image(images.decode(data), 10**9))
    for array in (
        rng.integers(0, 65535, (30, 40, 4), dtype=np.uint16),
        rng.integers(0, 65535, (30, 40), dtype=np.uint16),
    ):
        ok, buffer = cv2.imencode(".png", array)
        data = buffer.tobytes()
        reference = prepare_image(images.decode(data), 10**9).astype(int)  # v // 257
        assert np.abs(images.decode_rgb8(data).astype(int) - reference).max() <= 1  # v >> 8


@pytest.mark.parametrize(
    ("data", "error"),
    [
        (b"", InputError),
        (b"GIF89a" + b"\x00" * 40, images.UnsupportedImageError),
        (b"\xff\xd8\xff\xda\x00\x08" + b"\x00" * 20, InputError),  # scan before any frame header
        (b"\xff\xd8\xff\xe0\x00\x00", InputError),  # segment length 0
        (png_bomb(16, 16)[:-12], InputError),  # no IEND
        (jpeg_bomb(16, 16)[:-2], InputError),  # no EOI
    ],
)
def test_malformed_bytes_are_input_errors(data, error):
    with pytest.raises(error):
        images.decode(data)


def test_http_errors_keep_their_statuses():
    limits = LimitsConfig()
    with pytest.raises(UnsupportedMediaTypeError):
        http_decode(b"BM" + b"\x00" * 60, limits)
    with pytest.raises(RequestInputError, match="items.3.image_b64"):
        http_decode(b"", limits, "items.3.image_b64")


# --------------------------------------------------------------------------- property-based fuzzing
@FUZZ
@given(st.binary(max_size=512))
def test_any_bytes_decode_or_raise_an_input_error(data):
    try:
        images.decode(data)
    except InputError:
        pass


@FUZZ
@given(st.binary(min_size=0, max_size=96), st.sampled_from([b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff"]))
def test_bytes_behind_an_image_signature_never_escape_as_another_error(tail, signature):
    try:
        images.decode_rgb8(signature + tail)
    except InputError:
        pass


@FUZZ
@given(
    st.integers(1, 48),
    st.integers(1, 48),
    st.sampled_from(["rgb8", "jpeg"]),
    st.integers(0, 2**31),
    st.text(st.sampled_from("abcXYZ019_-"), min_size=1, max_size=64),
)
def test_frames_round_trip(width, height, encoding, seq, vehicle):
    image = np.random.default_rng(seq).integers(0, 255, (height, width, 3), dtype=np.uint8)
    header = FrameHeader(
        vehicle=vehicle, seq=seq, stamp_s=seq / 10, width=width, height=height, encoding=encoding
    )
    decoded_header, pixels = decode_frame(encode_frame(header, image))
    assert decoded_header == header and pixels.shape == (height, width, 3)
    if encoding == "rgb8":
        assert np.array_equal(pixels, image)


def _mutations():
    image = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    frames = [
        encode_frame(FrameHeader(vehicle="v", seq=1, stamp_s=0.0, width=16, height=12, encoding=e), image)
        for e in ("rgb8", "jpeg")
    ]
    return st.tuples(
        st.sampled_from(frames), st.integers(0, 400), st.binary(min_size=1, max_size=8), st.integers(-1, 64)
    )


@FUZZ
@given(_mutations())
def test_mutated_and_random_frames_only_ever_raise_contract_errors(case):
    frame, position, patch, cut = case
    position = min(position, len(frame))
    mutated = frame[:position] + patch + frame[position + len(patch) :]
    if cut >= 0:
        mutated = mutated[: max(0, len(mutated) - cut)]
    try:
        header, pixels = decode_frame(mutated)
    except ContractError:
        return
    assert pixels.shape == (header.height, header.width, 3)


@FUZZ
@given(st.binary(max_size=256))
def test_random_payloads_only_ever_raise_contract_errors(data):
    for payload in (data, FRAME_MAGIC + data):
        try:
            decode_frame(payload)
        except ContractError:
            pass


def test_frame_header_length_and_payload_are_bounded():
    with pytest.raises(ContractError, match="header length"):
        decode_frame(struct.pack("<4sI", FRAME_MAGIC, 2**32 - 1) + b"{}")
    with pytest.raises(ContractError, match="limit"):
        decode_frame_header(FRAME_MAGIC + b"\x00" * (MAX_FRAME_BYTES + 1))
    deep = b"[" * 100_000 + b"]" * 100_000
    with pytest.raises(ContractError):
        decode_frame(struct.pack("<4sI", FRAME_MAGIC, len(deep)) + deep)


def test_a_compressed_png_of_many_chunks_within_limits_decodes():
    # Zero rows of a 2000x2000 gray PNG: small on the wire, within limits, decodes to exactly that size.
    row = b"\x00" * (1 + 2000)
    idat = zlib.compress(row * 2000, 9)

    def chunk(kind: bytes, body: bytes) -> bytes:
        return (
            struct.pack(">I", len(body))
            + kind
            + body
            + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)
        )

    data = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", 2000, 2000, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", idat)
        + chunk(b"IEND", b"")
    )
    assert len(data) < 20_000
    assert images.decode_rgb8(data).shape == (2000, 2000, 3)
