"""``truth_only(only=...)`` skips what cannot change that object's pixels: its truth must still be
exactly the full truth's entry for the object, whatever the pose, time and camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_service.camera import CameraConfig
from sim_service.render import Renderer
from sim_service.world import build_scene

CAMERAS = (CameraConfig(), CameraConfig(width=320, height=240))


def _poses(scene, rng: np.random.Generator, count: int) -> list[tuple[float, float, float]]:
    """Poses from the start to past the target, turned towards it, to the image edge and away."""
    e0, n0, _ = scene.start_pose
    te, tn, _ = scene.objects[scene.index_of(scene.target_id)].pose(0.0)
    out = [scene.start_pose]
    for _ in range(count):
        f, lateral = rng.uniform(0.0, 1.3), rng.uniform(-12.0, 12.0)
        length = math.hypot(te - e0, tn - n0) + 1e-9
        east = e0 + f * (te - e0) - lateral * (tn - n0) / length
        north = n0 + f * (tn - n0) + lateral * (te - e0) / length
        turn = rng.choice([0.0, 0.4, -0.4, 0.7, -0.7, math.pi, rng.uniform(-math.pi, math.pi)])
        out.append((east, north, math.atan2(tn - north, te - east) + turn))
    return out


@pytest.mark.parametrize("protocol", ["paper", "randomised"])
@pytest.mark.parametrize("task,layout,distractors", [(1, "A", "all"), (2, "B", "colour"), (3, "C", "none")])
def test_only_truth_is_the_full_truths_entry(protocol: str, task: int, layout: str, distractors: str) -> None:
    scene = build_scene(task, layout, distractors, seed=7 + task, protocol=protocol)
    rng = np.random.default_rng(task)
    for camera in CAMERAS:
        renderer = Renderer(camera)
        for pose in _poses(scene, rng, 6):
            t = float(rng.uniform(0.0, 600.0))  # moving traffic elsewhere on its route
            full = {o.id: o for o in renderer.truth_only(scene, pose, t).objects}
            for obj in scene.objects:
                only = renderer.truth_only(scene, pose, t, only=obj.id)
                assert only.objects == [full[obj.id]], (obj.id, pose, t)
