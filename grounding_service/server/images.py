"""Turning request bytes into RGB frames safely: PNG and JPEG only, size checked from the header first.

A 20000x20000 PNG of zeros is a few tens of kilobytes but 1.2 GB decoded, so the width and height are
read from the file header (PNG IHDR, JPEG SOFn) and checked against the limits before any pixel is
decoded. Nothing is ever unpickled.
"""

from __future__ import annotations

import base64
import binascii
import io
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
    """An HxWx3 uint8 RGB array from PNG/JPEG bytes.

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
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data), formats=["PNG" if kind == "png" else "JPEG"]) as image:
            image.load()  # raises on truncated data (Pillow does not pad truncated files by default)
            rgb = image if image.mode == "RGB" else image.convert("RGB")
            array = np.asarray(rgb, dtype=np.uint8)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, struct.error) as error:
        reason = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise RequestInputError(
            f"{field}: the {kind.upper()} data is truncated or corrupt ({reason})", field
        ) from None
    if array.ndim != 3 or array.shape[2] != 3:
        raise RequestInputError(f"{field}: decoded to shape {array.shape}, expected HxWx3", field)
    return array
