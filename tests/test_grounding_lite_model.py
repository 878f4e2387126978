"""Lite backend with its shipped crop model, on simulator renders and on bare images."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from grounding_service.lite.backend import LiteBackend
from grounding_service.lite.config import DEFAULT_WEIGHTS, LiteConfig
from grounding_service.vocabulary import CATEGORIES
from services.errors import InputError
from services.geometry import iou

#: Scene seeds for these tests; training draws its scene seeds from 10_000 upwards.
SEEDS = (3, 4)
#: Objects this visible and this large (pixels, shorter side) must be classified right.
CLEAR_VISIBILITY, CLEAR_SIDE_PX = 0.8, 8


@pytest.fixture(scope="module")
def backend() -> LiteBackend:
    lite = LiteBackend()
    lite.warmup()
    return lite


@pytest.fixture(scope="module")
def renders() -> list[tuple[int, np.ndarray, object]]:
    """(task, frame, frame labels) from each task's start pose, all Exp-3 distractors present."""
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import build_scene

    renderer = Renderer(CameraConfig())
    frames = []
    for seed in SEEDS:
        for task in (1, 2, 3):
            scene = build_scene(task, "A", "all", seed=seed)
            image, labels = renderer.render(scene, scene.start_pose, 0.0)
            frames.append((task, image, labels))
    return frames


def test_shipped_weights_are_small_and_load_without_pickled_code() -> None:
    assert DEFAULT_WEIGHTS.is_file()
    assert DEFAULT_WEIGHTS.stat().st_size < 10 * 1024 * 1024
    payload = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    assert payload["categories"][: len(CATEGORIES)] == list(CATEGORIES)
    assert payload["metadata"]["category_accuracy"] > 0.8


def test_shipped_model_classifies_rendered_objects_of_each_category(backend, renders) -> None:
    correct: dict[str, list[bool]] = {}
    for _, image, labels in renders:
        clear = [
            o
            for o in labels.objects
            if o.box is not None
            and o.visible_fraction >= CLEAR_VISIBILITY
            and min(o.box[2] - o.box[0], o.box[3] - o.box[1]) >= CLEAR_SIDE_PX
        ]
        outputs = backend.classify(image, [tuple(map(float, o.box)) for o in clear])
        predicted = outputs.p_category.argmax(1)
        for obj, k in zip(clear, predicted, strict=True):
            correct.setdefault(obj.category, []).append(backend.model.categories[k] == obj.category)
    assert len(correct) >= 6, sorted(correct)
    accuracy = {c: float(np.mean(v)) for c, v in correct.items()}
    overall = float(np.mean([x for v in correct.values() for x in v]))
    assert overall >= 0.85, accuracy
    assert min(accuracy.values()) >= 0.5, accuracy


DETECT_PROMPTS = {
    1: (
        ["magenta floating marker", "magenta ball"],
        ["red floating marker", "magenta buoy", "cylinder marker"],
    ),
    2: (["large green buoy", "green buoy"], ["green floating marker", "yellow buoy", "red buoy"]),
    3: (
        ["yellow patrol boat", "yellow boat"],
        ["red patrol boat", "yellow tugboat", "yellow container ship"],
    ),
}
TASK_TARGETS = {1: "magenta_floating_marker", 2: "large_green_buoy", 3: "yellow_patrol_boat"}


#: Start views per task that detection is checked on, and how many of them must show the target found.
DETECT_SEEDS, DETECT_FOUND = range(3, 13), 9


@pytest.mark.parametrize("task", [1, 2, 3])
def test_detect_finds_each_task_target_and_assigns_every_box_to_one_phrase(backend, task) -> None:
    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import build_scene

    renderer = Renderer(CameraConfig())
    found = []
    for seed in DETECT_SEEDS:
        scene = build_scene(task, "A", "all", seed=seed)
        image, labels = renderer.render(scene, scene.start_pose, 0.0)
        positive, negative = DETECT_PROMPTS[task]
        b_plus, b_minus = backend.detect(image, positive, negative)
        assert all(d.phrase in positive and not d.negative for d in b_plus)
        assert all(d.phrase in negative and d.negative for d in b_minus)
        plus_boxes = {d.box for d in b_plus}
        assert not plus_boxes & {d.box for d in b_minus}, "a box was given to two phrases"
        target = labels.get(TASK_TARGETS[task]).box
        # Found and framed (the benchmark's 0.5 is met on most views; start-pose views are among
        # the most cluttered, with look-alikes touching the target: a patrol boat with the yellow
        # tug close behind is sometimes boxed with it, so a rate, not every view).
        found.append(bool(b_plus) and max(iou(d.box, target) for d in b_plus) >= 0.4)
    assert sum(found) >= DETECT_FOUND, (task, found)


def test_verify_prefers_the_description_of_the_object(backend, renders) -> None:
    task, image, labels = renders[0]
    assert task == 1
    box = tuple(map(float, labels.get("magenta_floating_marker").box))
    sims = backend.verify(
        image, [box], ["magenta floating marker", "red floating marker", "yellow patrol boat"]
    )
    assert sims.shape == (1, 3) and np.all(np.abs(sims) <= 1.0)
    assert sims[0, 0] > 0.0 and sims[0, 0] > sims[0, 1] and sims[0, 0] > sims[0, 2]


def test_detect_is_deterministic_and_rejects_bad_images(backend, renders) -> None:
    _, image, _ = renders[2]
    first = backend.detect(image, ["yellow patrol boat"], ["red patrol boat"])
    second = LiteBackend().detect(image.copy(), ["yellow patrol boat"], ["red patrol boat"])
    assert [(d.box, d.score, d.phrase) for d in first[0]] == [(d.box, d.score, d.phrase) for d in second[0]]
    with pytest.raises(InputError, match="HxWx3 uint8"):
        backend.detect(image[..., 0], ["buoy"], [])
    with pytest.raises(InputError, match="HxWx3 uint8"):
        backend.detect(image.astype(np.float32), ["buoy"], [])


def test_a_missing_weights_file_names_the_training_command(tmp_path) -> None:
    from services.errors import ModelNotFoundError

    lite = LiteBackend(lite=LiteConfig(weights=tmp_path / "none.pt"))
    with pytest.raises(ModelNotFoundError, match="sgnav models train-lite"):
        lite.warmup()


def test_runtime_works_on_an_image_alone_without_the_simulator() -> None:
    """The backend needs pixels and words only: nothing of sim_service is even imported."""
    code = (
        "import sys, numpy as np\n"
        "from grounding_service.lite.backend import LiteBackend\n"
        "image = np.zeros((240, 320, 3), np.uint8)\n"
        "image[:100] = (150, 190, 230); image[100:] = (30, 70, 100)\n"
        "image[110:125, 150:162] = (220, 30, 190)\n"
        "b = LiteBackend(); plus, minus = b.detect(image, ['magenta floating marker'], ['red buoy'])\n"
        "b.verify(image, [d.box for d in plus], ['magenta floating marker']); b.embed_text(['buoy'])\n"
        "assert not [m for m in sys.modules if m.startswith('sim_service')], 'sim_service imported'\n"
        "print(len(plus))\n"
    )
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert int(done.stdout.strip()) >= 1
