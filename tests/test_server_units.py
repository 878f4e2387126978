"""Pieces of the grounding server on their own: image decoding limits, the session table, admission."""

from __future__ import annotations

import asyncio
import base64
import struct
import threading

import cv2
import numpy as np
import pytest

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import Grounder
from grounding_service.server.admission import Admission
from grounding_service.server.errors import (
    OverloadedError,
    PayloadTooLargeError,
    RequestInputError,
    UnsupportedMediaTypeError,
)
from grounding_service.server.images import decode_b64, decode_image, header_size, sniff
from grounding_service.server.sessions import GroundingSessions
from grounding_service.server.settings import ConcurrencyConfig, LimitsConfig
from tests.grounding_synth import SynthBackend
from tests.test_server_support import encode, harbour_frame, png_bomb

LIMITS = LimitsConfig()
DESCRIPTION = "the yellow patrol boat"


# --------------------------------------------------------------------------- images
@pytest.mark.parametrize("kind", [".png", ".jpg"])
def test_header_size_matches_the_encoded_frame(kind):
    data = encode(harbour_frame(320, 200), kind)
    assert header_size(data, sniff(data)) == (320, 200)


def test_progressive_jpeg_header_is_read():
    ok, buffer = cv2.imencode(
        ".jpg", np.zeros((90, 130, 3), np.uint8), [int(cv2.IMWRITE_JPEG_PROGRESSIVE), 1]
    )
    assert ok and header_size(buffer.tobytes(), "jpeg") == (130, 90)


def test_jpeg_bomb_is_refused_from_its_header_alone():
    # SOI, then a baseline SOF0 claiming 20000x20000 with 3 components, and nothing else.
    sof = (
        b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, 20000, 20000, 3) + b"\x01\x22\x00\x02\x11\x01\x03\x11\x01"
    )
    with pytest.raises(PayloadTooLargeError, match="20000x20000"):
        decode_image(b"\xff\xd8" + sof, LIMITS)


def test_png_bomb_is_refused_before_decoding():
    with pytest.raises(PayloadTooLargeError, match="20000x20000"):
        decode_image(png_bomb(), LIMITS)
    with pytest.raises(PayloadTooLargeError, match="per side"):
        decode_image(png_bomb(9000, 10), LIMITS)


def test_decoded_pixels_are_rgb_and_grayscale_alpha_are_kept_for_the_grounder():
    frame = harbour_frame(64, 48)
    assert np.array_equal(decode_image(encode(frame), LIMITS), frame)
    ok, gray = cv2.imencode(".png", frame[:, :, 0])
    assert ok and decode_image(gray.tobytes(), LIMITS).shape == (48, 64)
    rgba = np.dstack([frame, np.full((48, 64), 255, np.uint8)])
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGRA))
    assert ok and np.array_equal(decode_image(png.tobytes(), LIMITS), rgba)


@pytest.mark.parametrize(
    ("data", "error", "needle"),
    [
        (b"", RequestInputError, "empty"),
        (b"GIF89a....", UnsupportedMediaTypeError, "not a PNG or JPEG"),
        (encode(harbour_frame(64, 48))[:40], RequestInputError, "truncated"),
        (encode(harbour_frame(64, 48), ".jpg")[:300], RequestInputError, "truncated"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 4, RequestInputError, "header"),
    ],
)
def test_bad_image_bytes_name_the_problem(data, error, needle):
    with pytest.raises(error, match=needle):
        decode_image(data, LIMITS)


def test_base64_accepts_data_urls_and_refuses_garbage():
    raw = encode(harbour_frame(32, 24))
    assert decode_b64("data:image/png;base64," + base64.b64encode(raw).decode()) == raw
    with pytest.raises(RequestInputError, match="image_b64 is not valid base64"):
        decode_b64("abc$")


# --------------------------------------------------------------------------- sessions
class Clock:
    """A settable monotonic clock (seconds)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def grounder() -> Grounder:
    return Grounder(GroundingConfig(), SynthBackend())


def test_sessions_expire_after_the_ttl_and_drop_the_cache(grounder):
    clock = Clock()
    sessions = GroundingSessions(grounder, ttl_s=60, max_sessions=10, clock=clock)
    seen = sessions.ground(harbour_frame(), DESCRIPTION, "v1")
    assert seen.z_t[0] == 1.0
    clock.now += 30
    assert sessions.expire() == 0 and sessions.info("v1").idle_s == pytest.approx(30)
    clock.now += 31
    assert sessions.expire() == 1 and sessions.info("v1") is None
    # The expired session's cache is gone too: a miss now gives the null state, not an aged box.
    with pytest.raises(RequestInputError, match="description is missing"):
        sessions.ground(harbour_frame(target=False), None, "v1")
    assert sessions.ground(harbour_frame(target=False), DESCRIPTION, "v1").z_t[0] == 0.0


def test_least_recently_used_session_is_dropped_beyond_the_cap(grounder):
    sessions = GroundingSessions(grounder, ttl_s=600, max_sessions=2)
    for name in ("a", "b"):
        sessions.set_description(name, DESCRIPTION)
    sessions.info("a")  # reading does not refresh
    sessions.ground(harbour_frame(), None, "a")  # using does
    sessions.set_description("c", DESCRIPTION)
    assert sessions.info("b") is None and sessions.info("a") is not None and len(sessions) == 2


def test_refused_description_keeps_the_old_one(grounder):
    sessions = GroundingSessions(grounder, ttl_s=600, max_sessions=4)
    sessions.set_description("v2", DESCRIPTION)
    with pytest.raises(RequestInputError, match="description"):
        sessions.ground(harbour_frame(), "x" * 2001, "v2")
    assert sessions.current_description("v2") == DESCRIPTION
    with pytest.raises(RequestInputError, match="session"):
        sessions.set_description("no spaces", DESCRIPTION)


def test_calls_of_one_session_are_serialised(grounder):
    sessions = GroundingSessions(grounder, ttl_s=600, max_sessions=4)
    frames = [harbour_frame(seed=i) for i in range(12)]
    threads = [threading.Thread(target=sessions.ground, args=(f, DESCRIPTION, "v3")) for f in frames]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert sessions.info("v3").frames == 12


# --------------------------------------------------------------------------- admission
def test_admission_refuses_beyond_running_plus_queued():
    async def scenario() -> tuple[list[object], int]:
        admission = Admission(ConcurrencyConfig(max_concurrency=1, max_queue=2, retry_after_s=3))
        gate = threading.Event()
        tasks = [asyncio.create_task(admission.run(gate.wait, 10)) for _ in range(3)]
        while admission.admitted < 3:
            await asyncio.sleep(0)
        with pytest.raises(OverloadedError, match=r"waiting \(limit 1 \+ 2\)") as refused:
            await admission.run(gate.wait, 10)
        gate.set()
        return await asyncio.gather(*tasks), refused.value.retry_after_s

    results, retry_after = asyncio.run(scenario())
    assert results == [True, True, True] and retry_after == 3
