"""Turning request bytes into RGB frames safely: PNG and JPEG only, size checked from the header first.

A 20000x20000 PNG of zeros is a few tens of kilobytes but 1.2 GB decoded, so the width and height are
read from the file header (PNG IHDR, JPEG SOFn) and checked against the limits before any pixel is
decoded. Nothing is ever unpickled.
"""

from __future__ import annotations

import base64
import binascii
import re
import struct
from typing import Literal

import numpy as np

from grounding_service.server.errors import PayloadTooLargeError, RequestInputError, UnsupportedMediaTypeError
from grounding_service.server.settings import LimitsConfig

ImageKind = Literal["png", "jpeg"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"
#: JPEG start-of-frame markers that carry the image size (C4 DHT, C8 JPG and CC DAC are not frames).
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
#: Bytes at the end of a PNG searched for the IEND chunk (it is the last 12, writers may pad a little).
_PNG_TAIL_BYTES = 64
_DATA_URL = re.compile(r"^data:image/[a-z+.-]+;base64,", re.IGNORECASE)


def sniff(data: bytes) -> ImageKind | None:
    """``'png'`` or ``'jpeg'`` from the magic bytes, else None."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
    return None


def header_size(data: bytes, kind: ImageKind) -> tuple[int, int] | None:
    """``(width, height)`` in pixels read from the PNG IHDR chunk or the first JPEG SOFn segment."""
    if kind == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        return struct.unpack(">II", data[16:24])
    position = 2
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            return None
        marker = data[position + 1]
        if marker == 0xFF:  # fill byte
            position += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # segments without a length
            position += 2
            continue
        (length,) = struct.unpack(">H", data[position + 2 : position + 4])
        if marker in _JPEG_SOF:
            if position + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[position + 5 : position + 9])
            return width, height
        position += 2 + length
    return None


def decode_b64(text: str, field: str = "image_b64") -> bytes:
    """Bytes of a base64 (or ``data:image/...;base64,``) string; 422 naming ``field`` if invalid."""
    body = _DATA_URL.sub("", text.strip(), count=1)
    try:
        return base64.b64decode(body, validate=True)
    except (binascii.Error, ValueError):
        raise RequestInputError(
            f"{field} is not valid base64 ({len(text)} characters): send the PNG/JPEG file base64-encoded",
            field,
        ) from None


def decode_image(data: bytes, limits: LimitsConfig, field: str = "image") -> np.ndarray:
    """The pixels of PNG/JPEG bytes: HxWx3 RGB (grayscale, RGBA and 16-bit kept, as ``sgnav ground`` reads).

    Raises:
        RequestInputError: empty, truncated or corrupt image (422).
        UnsupportedMediaTypeError: not a PNG or JPEG (415).
        PayloadTooLargeError: wider, taller or more pixels than the limits (413).
    """
    if not data:
        raise RequestInputError(f"{field} is empty (0 bytes): send a PNG or JPEG file", field)
    kind = sniff(data)
    if kind is None:
        raise UnsupportedMediaTypeError(
            f"{field} is not a PNG or JPEG image (starts with {data[:8]!r}); send image/png or image/jpeg",
            field,
        )
    size = header_size(data, kind)
    if size is None:
        raise RequestInputError(f"{field}: the {kind.upper()} header is truncated or corrupt", field)
    width, height = size
    if width <= 0 or height <= 0:
        raise RequestInputError(f"{field}: the {kind.upper()} header says {width}x{height} pixels", field)
    if max(width, height) > limits.max_image_side or width * height > limits.max_image_pixels:
        raise PayloadTooLargeError(
            f"{field} is {width}x{height} = {width * height} pixels; the limit is {limits.max_image_pixels} "
            f"pixels and {limits.max_image_side} per side: scale it down",
            field,
        )
    return _decode_pixels(data, kind, field)


def _decode_pixels(data: bytes, kind: ImageKind, field: str) -> np.ndarray:
    import cv2

    # A PNG ends with its IEND chunk; without it the file was cut short (libpng only warns on stderr).
    if kind == "png" and b"IEND" not in data[-_PNG_TAIL_BYTES:]:
        raise RequestInputError(f"{field}: the PNG data is truncated (no IEND chunk at the end)", field)
    # OpenCV releases the GIL while decoding (Pillow's copy-out holds it); UNCHANGED keeps grayscale,
    # alpha and 16-bit pixels for the Grounder to convert, exactly as `sgnav ground` reads files.
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise RequestInputError(f"{field}: the {kind.upper()} data is truncated or corrupt", field)
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    return image
