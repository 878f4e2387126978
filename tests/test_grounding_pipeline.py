"""The Grounder end to end on synthetic harbour frames: selection, z_t, sessions, ablations, bad input."""

from __future__ import annotations

import dataclasses
import threading

import numpy as np
import pytest

from grounding_service.config import GroundingConfig
from grounding_service.pipeline import STAGES, Grounder, load_backend, prepare_image
from services.contract import NULL_TARGET_STATE, GroundingResult
from services.errors import ConfigError, InputError
from services.geometry import iou
from services.target_state import TargetState
from tests.grounding_synth import Obj, SynthBackend, draw_scene

OBJECTS = [
    Obj("floating_marker", "magenta", 60, 150, 20),  # 0: task 1 target
    Obj("floating_marker", "red", 100, 150, 20),  # colour distractor
    Obj("buoy", "magenta", 140, 160, 24),  # semantic distractor
    Obj("cylinder_marker", "magenta", 180, 160, 26),  # shape distractor
    Obj("buoy", "green", 220, 170, 40),  # 4: task 2 target (large)
    Obj("buoy", "green", 260, 150, 14),  # small green buoy
    Obj("patrol_boat", "yellow", 90, 220, 30),  # 6: task 3 target
    Obj("tugboat", "yellow", 200, 225, 30),
    Obj("patrol_boat", "red", 280, 210, 20),
]
IMG, BOXES = draw_scene(OBJECTS)


@pytest.fixture(scope="module")
def grounder() -> Grounder:
    # Synthetic frames come from no camera: sizes are compared with each other only.
    return Grounder(GroundingConfig(camera=None), SynthBackend())


@pytest.mark.parametrize(
    ("text", "index"),
    [
        ("Go to the magenta target point.", 0),
        ("Head to the pink-purple target point.", 0),
        ("Ignore the boats and move to the magenta point.", 0),
        ("Go to the larger green buoy.", 4),
        ("Go to the largest green buoy instead of the small one.", 4),
        ("the smallest green buoy", 5),
        ("Navigate to the yellow patrol boat.", 6),
        ("I want you to approach the yellow patrol boat as the final destination in this scene.", 6),
        ("head for the crimson patrol craft", 8),
    ],
)
def test_grounds_the_instructed_object(grounder: Grounder, text: str, index: int) -> None:
    result = grounder.ground(IMG, text)
    assert result.target is not None
    assert iou(tuple(result.target.box), BOXES[index]) > 0.7


@pytest.mark.parametrize(
    "text", ["the blue tanker", "the orange cylinder marker", "go to the lighthouse", "Gehe zur Boje"]
)
def test_absent_objects_give_no_target(grounder: Grounder, text: str) -> None:
    result = grounder.ground(IMG, text)
    assert result.target is None and tuple(result.z_t) == NULL_TARGET_STATE


def test_result_contract(grounder: Grounder) -> None:
    result = grounder.ground(IMG, "Navigate to the yellow patrol boat.")
    again = GroundingResult.model_validate_json(result.model_dump_json())
    assert again == result
    assert set(result.timings_ms) == set(STAGES) and all(v >= 0 for v in result.timings_ms.values())
    assert result.timings_ms["total"] >= result.timings_ms["detect"]
    x1, y1, x2, y2 = result.target.box
    assert result.target.box_norm == pytest.approx([x1 / 320, y1 / 240, x2 / 320, y2 / 240])
    z = TargetState.from_vector(result.z_t)
    assert z.chi == 1 and z.x == pytest.approx((x1 + x2) / 640)
    assert z.rho == pytest.approx(z.w * z.h, rel=1e-5)
    assert z.q == pytest.approx(result.target.score) and z.eta == 0 and z.is_fresh
    assert result.prompts.positive[0] == "yellow patrol boat" and "tugboat" in result.prompts.negative
    assert result.image.width == 320 and result.backend == "synth"


def test_sessions_cache_then_expire(grounder: Grounder) -> None:
    empty = np.array(draw_scene([])[0])
    first = TargetState.from_vector(grounder.ground(IMG, "the magenta ball", session="asv0").z_t)
    assert first.is_fresh
    cached = grounder.ground(empty, "the magenta ball", session="asv0")
    state = TargetState.from_vector(cached.z_t)
    assert cached.target is None and state.is_valid and state.eta == pytest.approx(0.5)
    assert state == dataclasses.replace(first, eta=state.eta)  # same box and confidence, older
    assert tuple(grounder.ground(empty, "the magenta ball", session="other").z_t) == NULL_TARGET_STATE
    grounder.reset_session("asv0")
    assert tuple(grounder.ground(empty, "the magenta ball", session="asv0").z_t) == NULL_TARGET_STATE
    assert grounder.expire_sessions(now=1e18) >= 2 and grounder.session_count == 0
    with pytest.raises(InputError):
        grounder.ground(IMG, "the magenta ball", session="  ")


def test_stateless_call_does_not_cache(grounder: Grounder) -> None:
    grounder.ground(IMG, "the magenta ball")
    empty = draw_scene([])[0]
    assert tuple(grounder.ground(empty, "the magenta ball").z_t) == NULL_TARGET_STATE


def test_filtering_ablation_lets_distractor_boxes_through() -> None:
    objs = [Obj("floating_marker", "magenta", 60, 150, 20), Obj("floating_marker", "magenta", 200, 60, 50)]
    img, boxes = draw_scene(objs, size=(320, 240))  # the second "floats" in the sky, above the horizon
    full = Grounder(GroundingConfig(), SynthBackend()).ground(img, "the magenta ball")
    assert iou(tuple(full.target.box), boxes[0]) > 0.7
    assert "geometry" in [c.rejected_by for c in full.candidates]
    ablated = Grounder(GroundingConfig(filtering=False), SynthBackend()).ground(img, "the magenta ball")
    assert all(c.rejected_by is None for c in ablated.candidates[:1])
    assert iou(tuple(ablated.target.box), boxes[1]) > 0.5  # the prominent implausible box wins


def test_verification_ablation_uses_detector_score() -> None:
    backend = SynthBackend()
    result = Grounder(GroundingConfig(semantic_verification=False), backend).ground(IMG, "the yellow vessel")
    assert backend.calls["verify"] == 0
    assert all(c.similarity is None for c in result.candidates)
    best = max(result.candidates, key=lambda c: c.det_score)
    assert result.target.box == best.box
    assert TargetState.from_vector(result.z_t).q == pytest.approx(1 / (1 + np.exp(-2.0 * best.det_score)))


def test_backend_threshold_defaults_apply_unless_set() -> None:
    class Calibrated(SynthBackend):
        threshold_defaults = {"tau_s": 0.95}

    assert Grounder(GroundingConfig(), Calibrated()).thresholds.tau_s == 0.95
    explicit = GroundingConfig.model_validate({"thresholds": {"tau_s": 0.1}})
    assert Grounder(explicit, Calibrated()).thresholds.tau_s == 0.1


def test_concurrent_sessions(grounder: Grounder) -> None:
    errors: list[BaseException] = []

    def work(name: str) -> None:
        try:
            for _ in range(5):
                assert grounder.ground(IMG, "the magenta ball", session=name).target is not None
        except BaseException as exc:  # noqa: BLE001 - surfaced below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(f"v{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


@pytest.mark.parametrize(
    "text",
    ["", "   ", "x" * 10_000, "🚤🛟🚤", "?!"],
)
def test_bad_descriptions(grounder: Grounder, text: str) -> None:
    with pytest.raises(InputError):
        grounder.ground(IMG, text)


def test_image_conversions(grounder: Grounder) -> None:
    gray = IMG.mean(axis=2).astype(np.uint8)
    assert prepare_image(gray, 10**9).shape == (240, 320, 3)
    rgba = np.dstack([IMG, np.full(IMG.shape[:2], 255, np.uint8)])
    assert np.array_equal(prepare_image(rgba, 10**9), IMG)
    deep = IMG.astype(np.uint16) * 257
    assert np.array_equal(prepare_image(deep, 10**9), IMG)
    assert np.array_equal(prepare_image(IMG.astype(np.float32) / 255, 10**9), IMG)
    assert grounder.ground(deep, "the magenta ball").target is not None
    assert grounder.ground(gray, "the magenta ball").target is None  # no colour left: explicit null target


@pytest.mark.parametrize(
    "image",
    [
        np.zeros((0, 10, 3), np.uint8),
        np.zeros((10, 10, 2), np.uint8),
        np.zeros((4, 4, 3), np.int64),
        np.full((4, 4, 3), np.nan, np.float32),
        "not an image",
    ],
)
def test_bad_images(grounder: Grounder, image) -> None:
    with pytest.raises(InputError):
        grounder.ground(image, "the red buoy")


def test_huge_image_refused_before_work() -> None:
    backend = SynthBackend()
    g = Grounder(GroundingConfig(max_image_pixels=1000), backend)
    with pytest.raises(InputError, match="MP"):
        g.ground(np.zeros((100, 100, 3), np.uint8), "the red buoy")
    assert backend.calls["detect"] == 0


def test_load_backend_unknown_raises() -> None:
    config = GroundingConfig().model_copy(update={"backend": "nope"})
    with pytest.raises(ConfigError):
        load_backend(config)


def test_config_validation() -> None:
    with pytest.raises(ValueError):
        GroundingConfig.model_validate({"thresholds": {"geometry": {"submarine": {}}}})
    with pytest.raises(ValueError):
        GroundingConfig.model_validate({"unknown_key": 1})
    cfg = GroundingConfig.model_validate({"thresholds": {"geometry": {"buoy": {"max_area": 0.1}}}})
    assert cfg.thresholds.geometry["buoy"].max_area == 0.1 and "tanker" in cfg.thresholds.geometry


def test_backend_horizon_estimate_is_used() -> None:
    class TellsHorizon(SynthBackend):
        def detect(self, image, positive, negative):
            pos, neg = super().detect(image, positive, negative)
            tag = lambda d: type(d)(d.box, d.score, d.phrase, d.negative, {"horizon_y": 10.0})  # noqa: E731
            return [tag(d) for d in pos], [tag(d) for d in neg]

    img, boxes = draw_scene([Obj("floating_marker", "magenta", 200, 60, 30)])  # above the painted horizon
    assert Grounder(GroundingConfig(), SynthBackend()).ground(img, "the magenta ball").target is None
    told = Grounder(GroundingConfig(), TellsHorizon()).ground(img, "the magenta ball")
    assert told.target is not None and iou(tuple(told.target.box), boxes[0]) > 0.7


@pytest.mark.parametrize("name", ["lite", "hf"])
def test_load_backend_builds_the_named_backend_lazily(name: str) -> None:
    backend = load_backend(GroundingConfig(backend=name))
    assert backend.name == name  # weights load on first use, not here
