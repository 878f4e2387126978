"""Turning request bytes into RGB frames safely: the HTTP face of :mod:`services.images`.

The width and height are read from the file header (PNG IHDR, JPEG SOFn) and checked against the limits
before any pixel is decoded (a 20000x20000 PNG of zeros is a few tens of kilobytes but 1.2 GB decoded);
the shared decoder's errors become 413 (too large), 415 (not PNG/JPEG) or 422 (truncated, corrupt), each
naming the request field. Nothing is ever unpickled.
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import re
from collections.abc import Iterator

import numpy as np

from grounding_service.server.errors import PayloadTooLargeError, RequestInputError, UnsupportedMediaTypeError
from grounding_service.server.settings import LimitsConfig
from services import images
from services.errors import InputError
from services.images import ImageHeader, header_size, sniff  # noqa: F401 - part of this module's API

_DATA_URL = re.compile(r"^data:image/[a-z+.-]+;base64,", re.IGNORECASE)


def image_limits(limits: LimitsConfig) -> images.ImageLimits:
    """The shared decoder's limits for this server's configuration."""
    return images.ImageLimits(max_pixels=limits.max_image_pixels, max_side=limits.max_image_side)


@contextlib.contextmanager
def _as_http(field: str) -> Iterator[None]:
    try:
        yield
    except images.ImageTooLargeError as error:
        raise PayloadTooLargeError(str(error), field) from None
    except images.UnsupportedImageError as error:
        raise UnsupportedMediaTypeError(str(error), field) from None
    except RequestInputError:
        raise
    except InputError as error:  # the decoder names ``field`` (its ``source``) in every message
        raise RequestInputError(str(error), field) from None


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


def check_image(data: bytes, limits: LimitsConfig, field: str = "image") -> ImageHeader:
    """The image's header, checked against the limits without decoding (413/415/422 naming ``field``)."""
    with _as_http(field):
        return images.probe(data, image_limits(limits), field)


def decode_image(data: bytes, limits: LimitsConfig, field: str = "image", rgb8: bool = False) -> np.ndarray:
    """The pixels of PNG/JPEG bytes: HxWx3 RGB; with ``rgb8=False`` grayscale, RGBA and 16-bit are kept
    (as ``sgnav ground`` reads files), with ``rgb8=True`` converted exactly as the Grounder would, at a
    fraction of its peak memory.

    Raises:
        RequestInputError: empty, truncated or corrupt image (422).
        UnsupportedMediaTypeError: not a PNG or JPEG (415).
        PayloadTooLargeError: wider, taller or more pixels than the limits (413).
    """
    with _as_http(field):
        decoder = images.decode_rgb8 if rgb8 else images.decode
        return decoder(data, image_limits(limits), field)
