"""Rendered, domain-randomised training frames with their instance truth (the simulator's id mask).

Scenes come from the clean split (:mod:`.scenes`); each is viewed from several camera poses (lined
up on a pair of objects so that the nearer stands in front of the farther, an approach from the
start pose towards a target candidate, or a free view at a random range and bearing) and times
(traffic moves). Every frame is randomised (:mod:`.augment`) and stored as JPEG bytes with one
label per visible object: its visible box (pixels), category, colour (as painted in this scene) and
visible fraction. Only training imports this module (it imports the simulator).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from training.lite.augment import augment, encode_jpeg, visible_boxes
from training.lite.dataset import ObjectLabel
from training.lite.scenes import CAMERA_VARIANTS, draw_camera, draw_scene

#: Camera placement around a chosen object: range (metres) drawn log-uniform, heading offset
#: (radians) uniform within this of the bearing to the object, and clearance from obstacles (metres).
RANGE_M = (6.0, 140.0)
HEADING_JITTER_RAD = 0.6
CLEARANCE_M = 3.0
#: Time (seconds) at which a view is rendered is drawn uniformly from [0, this): traffic moves.
MAX_TIME_S = 120.0
#: Attempts to find a free camera position before falling back to the scene's start pose.
POSE_ATTEMPTS = 40
#: Share of views taken on an approach: from the scene's start pose part of the way towards a
#: target candidate (as an episode sees them); the others look from anywhere.
APPROACH_SHARE = 0.35
APPROACH_PROGRESS = (0.0, 0.85)
APPROACH_HEADING_RAD = 0.35
#: Share of views lined up on a pair of objects, the nearer one in front of the farther (overlapping
#: in view: the hard case for instance separation), from this range (m) behind the nearer one and
#: this far off the line (radians).
PAIR_SHARE = 0.25
PAIR_RANGE_M = (12.0, 90.0)
PAIR_OFFSET_RAD = 0.12


@dataclass(frozen=True)
class Frame:
    """One training frame: JPEG bytes (RGB when decoded) and its object labels."""

    jpeg: bytes
    labels: tuple[ObjectLabel, ...]


def sample_pose(scene, rng: np.random.Generator) -> tuple[tuple[float, float, float], float]:
    """A camera pose looking roughly at an object, and a render time.

    Args:
        scene: a ``sim_service.world.Scene``.
        rng: seeded generator.

    Returns:
        ``((east_m, north_m, heading_rad), t_s)``; the scene's start pose if no free spot is found.
    """
    from shapely.geometry import Point

    t = float(rng.uniform(0.0, MAX_TIME_S))
    water = scene.water_polygon
    obstacles = scene.obstacles(t)
    focus = [o for o in scene.objects if o.role == "target_candidate"]
    mode = rng.uniform()
    if mode < PAIR_SHARE and len(scene.objects) >= 2:
        front, back = rng.choice(len(scene.objects), 2, replace=False)
        fe, fn = scene.objects[int(front)].position(t)
        be, bn = scene.objects[int(back)].position(t)
        away = math.atan2(fn - bn, fe - be) + rng.uniform(-PAIR_OFFSET_RAD, PAIR_OFFSET_RAD)
        distance = math.exp(rng.uniform(math.log(PAIR_RANGE_M[0]), math.log(PAIR_RANGE_M[1])))
        east, north = fe + distance * math.cos(away), fn + distance * math.sin(away)
        spot = Point(east, north)
        if water.contains(spot) and all(g.distance(spot) >= CLEARANCE_M for g in obstacles):
            heading = math.atan2(fn - north, fe - east) + rng.uniform(
                -APPROACH_HEADING_RAD, APPROACH_HEADING_RAD
            )
            return (east, north, heading), t
    elif focus and mode < PAIR_SHARE + APPROACH_SHARE:
        obj = focus[int(rng.integers(len(focus)))]
        oe, on = obj.position(t)
        se, sn, _ = scene.start_pose
        progress = rng.uniform(*APPROACH_PROGRESS)
        east, north = se + progress * (oe - se), sn + progress * (on - sn)
        heading = math.atan2(on - north, oe - east) + rng.uniform(-APPROACH_HEADING_RAD, APPROACH_HEADING_RAD)
        spot = Point(east, north)
        if water.contains(spot) and all(g.distance(spot) >= CLEARANCE_M for g in obstacles):
            return (east, north, heading), t
    for _ in range(POSE_ATTEMPTS):
        obj = scene.objects[int(rng.integers(len(scene.objects)))]
        oe, on = obj.position(t)
        distance = math.exp(rng.uniform(math.log(RANGE_M[0]), math.log(RANGE_M[1])))
        bearing = rng.uniform(-math.pi, math.pi)
        east, north = oe + distance * math.cos(bearing), on + distance * math.sin(bearing)
        spot = Point(east, north)
        if not water.contains(spot) or any(g.distance(spot) < CLEARANCE_M for g in obstacles):
            continue
        heading = math.atan2(on - north, oe - east) + rng.uniform(-HEADING_JITTER_RAD, HEADING_JITTER_RAD)
        return (east, north, heading), t
    return tuple(scene.start_pose), t


def render_frames(n_frames: int, split: str, seed: int, views_per_scene: int, progress=None) -> list[Frame]:
    """Render ``n_frames`` randomised views of clean-split scenes.

    Args:
        n_frames: frames to render.
        split: "train" or "val": the two draw their scenes from independent streams.
        seed: the run's seed.
        views_per_scene: camera poses per scene.
        progress: optional ``(rich.progress.Progress, task_id)`` advanced once per frame.

    Returns:
        The frames, in order (same arguments, same frames).
    """
    from sim_service.camera import CameraConfig, PinholeCamera
    from sim_service.render import Renderer

    renderers = [Renderer(CameraConfig(**variant)) for variant in CAMERA_VARIANTS]
    horizons = [PinholeCamera(CameraConfig(**variant)).horizon_v for variant in CAMERA_VARIANTS]
    stream = zlib.crc32(split.encode())
    frames: list[Frame] = []
    scene_index = 0
    while len(frames) < n_frames:
        rng = np.random.default_rng([seed, stream, scene_index])
        scene = draw_scene(rng, task=1 + scene_index % 3)
        camera = draw_camera(rng)
        renderer = renderers[camera]
        for _ in range(min(views_per_scene, n_frames - len(frames))):
            pose, t = sample_pose(scene, rng)
            image, truth = renderer.render(scene, pose, t)
            mask = renderer.id_mask(scene, pose, t)
            image, occluder = augment(image, mask, horizons[camera], rng)
            labels = tuple(
                ObjectLabel(
                    v.box, truth.objects[v.index].category, truth.objects[v.index].colour, v.visible_fraction
                )
                for v in visible_boxes(mask, occluder, truth.objects)
            )
            frames.append(Frame(jpeg=encode_jpeg(image, rng), labels=labels))
            if progress is not None:
                progress[0].advance(progress[1])
        scene_index += 1
    return frames
