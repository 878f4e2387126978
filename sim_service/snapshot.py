"""One camera frame and its ground truth, written to a folder (``sgnav sim snapshot``).

``run(SnapshotConfig(...))`` builds the scene, chooses the pose, renders, and writes ``frame.png``
and ``truth.json`` atomically: both are rendered and encoded in memory first and then moved into
place, so an error leaves nothing half-written. The pose: ``range_m`` metres from the target facing
it; else, under the ``paper`` protocol, the start zone facing the target area with the instructed
target in view, and under ``randomised`` the episode's start pose exactly as drawn (the target may
be out of view: the policy has to find it). ``truth.json`` holds every object's world position
(``position_m``) and the camera pose (``ego``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from shapely.geometry import Point

from services.errors import ConfigError
from services.files import atomic_write_all
from sim_service.camera import CameraConfig
from sim_service.render import Renderer
from sim_service.truth import FrameTruth
from sim_service.world import Pose, Scene, build_scene, seeded_rng
from sim_service.world_data import Protocol

#: The instructed target must show at least this visible fraction from the default pose.
MIN_DEFAULT_VISIBLE = 0.5
#: Clearance (m) kept between the ASV's centre and any obstacle or the water boundary.
ASV_CLEARANCE_M = 1.2
#: Seeded jitter of ``--range`` poses: approach bearing and heading, radians.
RANGE_BEARING_JITTER_RAD = math.radians(12.0)
RANGE_HEADING_JITTER_RAD = math.radians(3.0)
RANGE_TRIES = 48
#: Offsets (m, metres right of the start heading) tried when the start pose hides the target.
START_SHIFTS_M = (0.0, 2.0, -2.0, 4.0, -4.0, 6.0, -6.0, 8.0, -8.0)


class SnapshotConfig(BaseModel):
    """What ``sgnav sim snapshot`` renders and where it writes."""

    model_config = ConfigDict(extra="forbid")

    task: int = Field(ge=1, le=3)
    layout: str = "A"
    distractors: str = "none"
    seed: int = Field(default=0, ge=0)
    range_m: float | None = Field(default=None, description="metres from the target; None: start pose")
    protocol: Protocol = "paper"
    out: Path
    world_dir: Path | None = None
    camera: CameraConfig = CameraConfig()


def _free(scene: Scene, east: float, north: float) -> bool:
    point = Point(east, north)
    if not scene.water_polygon.buffer(-ASV_CLEARANCE_M).contains(point):
        return False
    return all(point.distance(g) >= ASV_CLEARANCE_M for g in scene.obstacles(0.0))


def _facing(east: float, north: float, target: tuple[float, float]) -> float:
    return math.atan2(target[1] - north, target[0] - east)


def default_pose(scene: Scene, renderer: Renderer) -> Pose:
    """Paper protocol: the start pose, turned and shifted within the start zone until the target
    shows >= 0.5. Randomised: the start pose as drawn.

    Raises:
        ConfigError: (paper) no pose in the start zone shows the instructed target.
    """
    if scene.protocol == "randomised":
        return scene.start_pose
    target = scene.target()
    e, n, heading = scene.start_pose
    best: tuple[float, Pose] = (-1.0, scene.start_pose)
    for shift in START_SHIFTS_M:
        pe, pn = e + shift * math.sin(heading), n - shift * math.cos(heading)
        for pose in ((pe, pn, heading), (pe, pn, _facing(pe, pn, target.position()))):
            if shift and not _free(scene, pe, pn):
                continue
            fraction = renderer.truth_only(scene, pose).target().visible_fraction
            if fraction >= MIN_DEFAULT_VISIBLE:
                return pose
            best = max(best, (fraction, pose))
    raise ConfigError(
        f"layout {scene.layout}, task {scene.task}, seed {scene.seed}: the start zone never shows "
        f"'{scene.target_id}' (best visible fraction {best[0]:.2f}); move it or its occluders"
    )


def pose_at_range(scene: Scene, range_m: float, seed: int) -> Pose:
    """A pose ``range_m`` metres from the target's footprint, facing it, from the start side.

    The approach bearing (from the target towards the start zone) and the heading get seeded
    jitter; bearings that put the ASV on an obstacle or outside the water are skipped.

    Raises:
        ConfigError: (naming ``--range``) no such pose lies in open water.
    """
    if not math.isfinite(range_m) or range_m <= 0:
        raise ConfigError(f"--range {range_m}: must be a positive number of metres")
    target = scene.target()
    te, tn = target.position()
    footprint = target.footprint()
    se, sn, _ = scene.start_pose
    base = math.atan2(sn - tn, se - te)
    rng = seeded_rng(seed, "range", scene.target_id)
    for attempt in range(RANGE_TRIES):
        spread = 1.0 + attempt / 8  # widen the search when the nearby bearings are blocked
        bearing = base + rng.uniform(-1, 1) * RANGE_BEARING_JITTER_RAD * min(spread, 6.0)
        direction = np.array([math.cos(bearing), math.sin(bearing)])
        lo, hi = 0.0, range_m + target.size_m
        for _ in range(40):  # distance along the ray at which the footprint is range_m away
            mid = 0.5 * (lo + hi)
            gap = footprint.distance(Point(te + mid * direction[0], tn + mid * direction[1]))
            lo, hi = (mid, hi) if gap < range_m else (lo, mid)
        pe, pn = te + hi * direction[0], tn + hi * direction[1]
        if _free(scene, pe, pn):
            heading = _facing(pe, pn, (te, tn)) + rng.uniform(-1, 1) * RANGE_HEADING_JITTER_RAD
            return (float(pe), float(pn), float(heading))
    raise ConfigError(
        f"--range {range_m:g}: no pose {range_m:g} m from '{scene.target_id}' lies in open water of "
        f"layout {scene.layout}; use a smaller range"
    )


def snapshot(config: SnapshotConfig) -> tuple[np.ndarray, FrameTruth, Pose]:
    """Render the configured snapshot in memory: (frame RGB, truth, pose)."""
    scene = build_scene(
        config.task, config.layout, config.distractors, config.seed, config.world_dir, config.protocol
    )
    renderer = Renderer(config.camera)
    if config.range_m is None:
        pose = default_pose(scene, renderer)
    else:
        pose = pose_at_range(scene, config.range_m, config.seed)
    frame, truth = renderer.render(scene, pose, 0.0)
    return frame, truth.with_world(scene, pose, 0.0), pose


def write_outputs(files: dict[Path, bytes]) -> None:
    """Write output files together (see :func:`services.files.atomic_write_all`)."""
    for path in files:
        if path.is_dir():
            raise ConfigError(f"{path}: is a folder; remove it or choose another --out")
    atomic_write_all(files)


def encode_png(frame: np.ndarray) -> bytes:
    """PNG bytes of an RGB frame."""
    import cv2

    ok, buffer = cv2.imencode(".png", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    if not ok:
        raise ConfigError("could not encode the frame as PNG")
    return buffer.tobytes()


def run(config: SnapshotConfig) -> FrameTruth:
    """Render and write ``out/frame.png`` and ``out/truth.json``; returns the truth.

    Raises:
        ConfigError: bad task/layout/distractors/range/scene files, or ``out`` is not a folder.
    """
    frame, truth, _ = snapshot(config)
    png = encode_png(frame)
    document = json.dumps(truth.to_json(), indent=2).encode()
    out = config.out
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    write_outputs({out / "frame.png": png, out / "truth.json": document})
    return truth
