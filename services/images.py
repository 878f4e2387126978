"""The one place that turns PNG/JPEG bytes into pixels, and the one set of image limits.

Every decoder of the project goes through here: the HTTP server (multipart files, base64 JSON, batch
items), the Zenoh frame codec (``services.contract.decode_frame``) and ``sgnav ground --image``. The size
an image declares in its header (PNG IHDR, JPEG SOFn) is read and checked against :data:`MAX_IMAGE_PIXELS`
and :data:`MAX_IMAGE_SIDE` before a single pixel is decoded: a 16x16 JPEG whose header declares
65500x65500, or a 631-byte PNG declaring 20000x20000, is refused from its first few hundred bytes. Only
PNG and JPEG reach OpenCV (which would otherwise decode TIFF, WebP, PXM, ... with their own surprises), and
the decoded array must have the size the header declared.
"""

from __future__ import annotations

import contextlib
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.errors import InputError

#: Largest image any decoder accepts, in pixels (width * height): 4096 x 4096.
MAX_IMAGE_PIXELS = 4096 * 4096
#: Largest side of any image, in pixels.
MAX_IMAGE_SIDE = 8192
#: Largest encoded image file (PNG/JPEG bytes) any decoder accepts.
MAX_IMAGE_FILE_BYTES = 16 * 1024 * 1024
#: Bytes of the largest frame the server and the stream hold decoded: MAX_IMAGE_PIXELS as 8-bit RGB
#: (:func:`decode_rgb8`; OpenCV briefly holds a second buffer of that size while decoding).
MAX_DECODED_BYTES = MAX_IMAGE_PIXELS * 3
#: Images above this many pixels are decoded and grounded one at a time per process
#: (:func:`large_image_turn`), so that concurrent requests never hold more than one such frame at once.
LARGE_IMAGE_PIXELS = 2048 * 2048

ImageKind = Literal["png", "jpeg"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
JPEG_SIGNATURE = b"\xff\xd8\xff"
#: JPEG start-of-frame markers that carry the image size (C4 DHT, C8 JPG and CC DAC are not frames).
JPEG_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
#: Bytes at the end of a PNG searched for the IEND chunk (it is the last 12, writers may pad a little).
_PNG_TAIL_BYTES = 64
#: The JPEG end-of-image marker, searched for in the last bytes (writers may append a little padding).
_JPEG_EOI = b"\xff\xd9"
_JPEG_TAIL_BYTES = 64


class UnsupportedImageError(InputError):
    """The bytes are not a PNG or JPEG file (HTTP 415)."""


class ImageTooLargeError(InputError):
    """The image declares more pixels or a longer side than the limits allow, or the file is too big (413)."""


@dataclass(frozen=True)
class ImageLimits:
    """Limits one decoder applies; the defaults are the project's limits."""

    max_pixels: int = MAX_IMAGE_PIXELS
    max_side: int = MAX_IMAGE_SIDE
    max_file_bytes: int = MAX_IMAGE_FILE_BYTES


DEFAULT_LIMITS = ImageLimits()


@dataclass(frozen=True)
class ImageHeader:
    """What the file header says: format and size in pixels."""

    kind: ImageKind
    width: int
    height: int


def sniff(data: bytes) -> ImageKind | None:
    """``'png'`` or ``'jpeg'`` from the magic bytes, else None."""
    if data.startswith(PNG_SIGNATURE):
        return "png"
    if data.startswith(JPEG_SIGNATURE):
        return "jpeg"
    return None


def header_size(data: bytes, kind: ImageKind) -> tuple[int, int] | None:
    """``(width, height)`` read from the PNG IHDR chunk or the first JPEG SOFn segment; None if absent.

    The JPEG walk follows segment lengths, so a thumbnail inside an APPn segment is never taken for the
    frame, and it stops at the first start-of-scan: a frame header after entropy-coded data is no header.
    """
    if kind == "png":
        if len(data) < 24 or data[12:16] != b"IHDR":
            return None
        width, height = struct.unpack(">II", data[16:24])
        return int(width), int(height)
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
        if marker in (0xD9, 0xDA):  # end of image or start of scan before any frame header
            return None
        (length,) = struct.unpack(">H", data[position + 2 : position + 4])
        if length < 2:
            return None
        if marker in JPEG_SOF_MARKERS:
            if position + 9 > len(data):
                return None
            height, width = struct.unpack(">HH", data[position + 5 : position + 9])
            return int(width), int(height)
        position += 2 + length
    return None


def probe(data: bytes, limits: ImageLimits = DEFAULT_LIMITS, source: str = "image") -> ImageHeader:
    """The header of PNG/JPEG bytes, checked against ``limits``; no pixel is decoded.

    Raises:
        InputError: empty, or the header is truncated, corrupt or declares a zero size.
        UnsupportedImageError: not a PNG or JPEG.
        ImageTooLargeError: the file, its pixel count or one side is over the limits.
    """
    if not data:
        raise InputError(f"{source} is empty (0 bytes): send a PNG or JPEG file")
    kind = sniff(data)
    if kind is None:
        raise UnsupportedImageError(
            f"{source} is not a PNG or JPEG image (starts with {bytes(data[:8])!r}); "
            "send image/png or image/jpeg"
        )
    if len(data) > limits.max_file_bytes:
        raise ImageTooLargeError(
            f"{source} is {len(data)} bytes; the limit is {limits.max_file_bytes} bytes per image file"
        )
    size = header_size(data, kind)
    if size is None:
        raise InputError(f"{source}: the {kind.upper()} header is truncated or corrupt")
    width, height = size
    if width <= 0 or height <= 0:
        raise InputError(f"{source}: the {kind.upper()} header says {width}x{height} pixels")
    check_size(width, height, limits, source)
    return ImageHeader(kind, width, height)


def check_size(width: int, height: int, limits: ImageLimits = DEFAULT_LIMITS, source: str = "image") -> None:
    """:class:`ImageTooLargeError` if ``width`` x ``height`` is over the pixel or side limit."""
    if max(width, height) > limits.max_side or width * height > limits.max_pixels:
        raise ImageTooLargeError(
            f"{source} is {width}x{height} = {width * height} pixels ({width * height / 1e6:.1f} MP); the "
            f"limit is {limits.max_pixels} pixels ({limits.max_pixels / 1e6:.1f} MP) and {limits.max_side} "
            "per side: scale it down"
        )


def decode(data: bytes, limits: ImageLimits = DEFAULT_LIMITS, source: str = "image") -> np.ndarray:
    """The pixels of PNG/JPEG bytes as the file holds them: HxWx3 RGB, HxWx4 RGBA or HxW grayscale,
    8 or 16 bits (``sgnav ground``'s reading; the Grounder converts).

    Raises:
        InputError: empty, truncated or corrupt (and the subclasses of :func:`probe`).
    """
    header = probe(data, limits, source)
    return _decode_checked(data, header, source, rgb8=False)


def decode_rgb8(data: bytes, limits: ImageLimits = DEFAULT_LIMITS, source: str = "image") -> np.ndarray:
    """The pixels of PNG/JPEG bytes as contiguous HxWx3 uint8 RGB: grayscale replicated and alpha dropped,
    as the Grounder converts, by the decoder itself (libpng/libjpeg write 8-bit BGR rows, turned to RGB in
    place). The peak is twice the 8-bit result whatever the file holds; a 4096x4096 16-bit RGBA PNG read
    as it is and converted afterwards peaks at 256 MiB, this way at 96 MiB. The one difference from the
    Grounder's own conversion: 16-bit samples keep their high byte (v >> 8) instead of v // 257, at most
    one level apart."""
    header = probe(data, limits, source)
    return _decode_checked(data, header, source, rgb8=True)


def _decode_checked(data: bytes, header: ImageHeader, source: str, rgb8: bool) -> np.ndarray:
    import cv2

    kind = header.kind.upper()
    # A PNG ends with its IEND chunk; without it the file was cut short (libpng only warns on stderr).
    if header.kind == "png" and b"IEND" not in data[-_PNG_TAIL_BYTES:]:
        raise InputError(f"{source}: the PNG data is truncated (no IEND chunk at the end)")
    # FF D9 cannot occur inside entropy-coded data (FF is stuffed with 00 there): its absence near the
    # end means the file was cut short, which libjpeg only warns about before returning grey rows.
    if header.kind == "jpeg" and _JPEG_EOI not in data[-_JPEG_TAIL_BYTES:]:
        raise InputError(f"{source}: the JPEG data is truncated (no end-of-image marker)")
    # OpenCV releases the GIL while decoding. UNCHANGED keeps grayscale, alpha and 16-bit pixels; COLOR has
    # the codec write 8-bit BGR (EXIF orientation ignored: the size stays the header's).
    flags = cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION if rgb8 else cv2.IMREAD_UNCHANGED
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    except cv2.error as error:  # a header checked above can still hide a stream OpenCV refuses
        raise InputError(f"{source}: the {kind} data could not be decoded ({_first_line(error)})") from None
    if image is None:
        raise InputError(f"{source}: the {kind} data is truncated or corrupt")
    if (image.shape[1], image.shape[0]) != (header.width, header.height):
        raise InputError(
            f"{source}: the {kind} decodes to {image.shape[1]}x{image.shape[0]} but its header says "
            f"{header.width}x{header.height}"
        )
    if rgb8:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB, dst=image)  # in place: no second frame
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    return np.ascontiguousarray(image)


_large_image_lock = threading.Lock()


@contextlib.contextmanager
def large_image_turn(width: int, height: int) -> Iterator[None]:
    """Hold the process's one turn for an image over :data:`LARGE_IMAGE_PIXELS` (decode it and ground it
    inside); smaller images pass at once. Concurrent requests or stream workers then hold at most one
    large decoded frame at a time: the memory ceiling counts one."""
    if width * height <= LARGE_IMAGE_PIXELS:
        yield
        return
    with _large_image_lock:
        yield


def _first_line(error: Exception) -> str:
    text = str(error).strip().splitlines()
    return text[-1].strip()[:200] if text else type(error).__name__
