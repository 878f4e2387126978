"""The Grounder with the shipped lite backend on a rendered simulator frame (pixels only)."""

from __future__ import annotations

import math

import pytest

from grounding_service.pipeline import Grounder
from services.contract import NULL_TARGET_STATE
from services.geometry import iou
from services.target_state import TargetState
from sim_service.camera import CameraConfig
from sim_service.render import Renderer
from sim_service.world import build_scene


@pytest.fixture(scope="module")
def frame():
    scene = build_scene(2, layout="A", distractors="all", seed=0)
    e0, n0, _ = scene.start_pose
    te, tn = scene.target().position(0.0)
    image, truth = Renderer(CameraConfig(width=640, height=480)).render(
        scene, (e0, n0, math.atan2(tn - n0, te - e0)), 0.0
    )
    return image, truth


@pytest.fixture(scope="module")
def grounder() -> Grounder:
    g = Grounder()
    g.warmup()
    return g


def test_large_green_buoy_is_grounded_among_small_ones(grounder: Grounder, frame) -> None:
    image, truth = frame
    result = grounder.ground(image, "Go to the larger green buoy.")
    assert result.target is not None
    assert iou(tuple(result.target.box), truth.target().box) >= 0.5
    assert "size" in {c.rejected_by for c in result.candidates}  # the small green buoys lost on size
    state = TargetState.from_vector(result.z_t)
    assert state.is_fresh and 0 < state.q <= 1


def test_absent_object_is_not_grounded(grounder: Grounder, frame) -> None:
    result = grounder.ground(frame[0], "the blue tanker")
    assert result.target is None and tuple(result.z_t) == NULL_TARGET_STATE


def test_named_colour_binds_a_striped_mark(grounder: Grounder, frame) -> None:
    image, truth = frame
    mark = next(o for o in truth.objects if o.category == "safe_water_mark" and o.box is not None)
    found = grounder.ground(image, "the safe water buoy")
    assert found.target is not None and iou(tuple(found.target.box), mark.box) >= 0.5
    assert grounder.ground(image, "the grey safe water buoy").target is None  # the mark is red and white


@pytest.mark.parametrize("seed", [3, 5, 6, 8])
def test_distant_large_buoy_beats_a_nearer_small_one(grounder: Grounder, seed: int) -> None:
    # At the start pose the large buoy lies by the far quay and a small one nearby is taller in
    # pixels: only the distance cue, measured from the harbour's horizon, tells them apart.
    scene = build_scene(2, layout="A", distractors="all", seed=seed)
    e0, n0, _ = scene.start_pose
    te, tn = scene.target().position(0.0)
    image, truth = Renderer(CameraConfig(width=640, height=480)).render(
        scene, (e0, n0, math.atan2(tn - n0, te - e0)), 0.0
    )
    target = truth.target().box
    taller = [
        o
        for o in truth.objects
        if o.box is not None
        and o.category == "buoy"
        and o.id != truth.target().id
        and o.box[3] - o.box[1] > target[3] - target[1]
    ]
    assert taller, "the scene no longer shows the case this test is about"
    result = grounder.ground(image, "the large green buoy")
    assert result.target is not None and iou(tuple(result.target.box), target) >= 0.5
