"""``HarbourEnv``: an ASV approaching a described target in a seeded harbour (gymnasium ``SGNav/Harbour-v0``).

The policy sees its own motion, an obstacle sensor and the grounded target state ``z_t``
(paper section 3.3.1: ``o_policy = [o_env, z_t]``); it never sees where the target is. ``z_t``
comes from a pluggable :class:`~sim_service.source.TargetStateSource`, consulted with a rendered
frame every ``refresh_interval`` steps and aged in between (paper section 3.2.5).

## Action space
``Box(-1, 1, (2,), float32)``: ``[delta, v_cmd]``.

| index | meaning | scaling |
|---|---|---|
| 0 | yaw-rate command ``delta`` | ``r_cmd = delta * 20 deg/s``, positive turns to port |
| 1 | forward-speed command ``v_cmd`` | ``u_cmd = v_cmd * 2.5 m/s``; below 0 slow astern, ``-1`` = 0.5 m/s |

NaN, inf or values outside [-1, 1] raise ``services.errors.InputError`` (never clipped silently).

## Observation space
``observation="vector"``: ``Box(float32, (O_ENV_DIM + 8,))`` = ``concat(o_env, z_t)``.

| slice | content |
|---|---|
| 0:5 | surge / 2.5 m/s, sway / 1 m/s, yaw rate / 20 deg/s, previous delta, previous v_cmd |
| 5:20 | 15 range beams over the forward 180 deg (starboard to port) / 40 m (1 = free) |
| 20:28 | ``z_t = [chi, x, y, w, h, rho, q, eta]`` from the target source (null without one) |

``observation="image"``: ``Dict(state=Box(O_ENV_DIM), image=Box(uint8, (3, H, W)))``, the image
(camera at ``image_size``) re-rendered on refresh steps only.

## Rewards
See :mod:`sim_service.reward`: progress toward the target's stand-off region, image-plane
alignment, penalties for unsafe proximity, excessive approach speed and time; terminal bonus or
penalty per outcome. Weights in :class:`~sim_service.reward.RewardConfig`.

## Episode end
| outcome | when | flag |
|---|---|---|
| success | hull centre inside the instructed target's stand-off region | terminated |
| collision | hull circle touches any footprint or structure | terminated |
| wrong_target | hull centre inside another candidate's stand-off region | terminated |
| out_of_bounds | hull centre outside the water bounds | terminated |
| timeout | ``EnvConfig.max_episode_steps`` reached | truncated |

Set the step limit through ``EnvConfig.max_episode_steps`` (``gymnasium.make(ENV_ID,
config=EnvConfig(max_episode_steps=N))``): the registered ``TimeLimit`` is 600, the config's
default, and a shorter outer ``TimeLimit`` would truncate without the episode-end info below.

## Info
Every step: ``task, description, target_id, step, sim_time_s, pose (e, n, psi), z_t, refreshed,
reward_terms``, and ``refresh_truth`` (FrameTruth, for evaluation only) on refresh steps when a
source is set. At the end: ``outcome, wrong_target_id, collision_id, path_length_m,
shortest_path_m, completion_time_s, steps`` and the scene as placed (:meth:`HarbourEnv.scene_record`:
``protocol, start_pose, placements`` (object id -> ``[east_m, north_m, heading_rad]``),
``current_mps, wind_drift_mps``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from pydantic import BaseModel, ConfigDict, Field, field_validator

from services.errors import ConfigError, InputError
from services.target_state import DEFAULT_REFRESH_INTERVAL_STEPS, Z_DIM, null_target_state
from sim_service import ENV_ID, REGISTERED_MAX_EPISODE_STEPS, seeds  # noqa: F401  (re-exported)
from sim_service.camera import CameraConfig
from sim_service.dynamics import ASVDynamics, DynamicsConfig, validate_action, wrap_angle
from sim_service.governor import GovernorConfig, bow_beams, govern_v_cmd
from sim_service.paths import shortest_path_m
from sim_service.reward import RewardConfig, RewardTerms, step_reward
from sim_service.sensors import (
    ObstacleField,
    Owner,
    SensorConfig,
    beam_angles,
    build_o_env,
    o_env_bounds,
)
from sim_service.source import TargetStateSource
from sim_service.world import DISTRACTOR_SETS, Scene, build_scene

#: Default step limit (also the registered ``max_episode_steps``).
DEFAULT_MAX_EPISODE_STEPS = REGISTERED_MAX_EPISODE_STEPS
#: Keys ``reset(options=...)`` accepts.
RESET_OPTIONS = frozenset({"task", "layout", "distractors", "description", "start"})


class EnvConfig(BaseModel):
    """Everything that defines a HarbourEnv; pydantic-validated."""

    model_config = ConfigDict(extra="forbid")

    layout: str = "A"
    #: Scene protocol (``sim_service.world``): the paper's placements, or everything drawn per episode.
    protocol: Literal["paper", "randomised"] = "paper"
    tasks: tuple[int, ...] = Field((1, 2, 3), min_length=1, description="Sampled uniformly per episode")
    distractors: str = "none"
    refresh_interval: int = Field(
        DEFAULT_REFRESH_INTERVAL_STEPS, ge=1, le=1000, description="Steps between target-state refreshes"
    )
    max_episode_steps: int = Field(DEFAULT_MAX_EPISODE_STEPS, ge=1)
    observation: Literal["vector", "image"] = "vector"
    image_size: tuple[int, int] = Field((84, 84), description="(width, height) px of image observations")
    camera: CameraConfig = Field(default_factory=CameraConfig)
    reward: RewardConfig = Field(default_factory=RewardConfig)
    dynamics: DynamicsConfig = Field(default_factory=DynamicsConfig)
    sensor: SensorConfig = Field(default_factory=SensorConfig)
    #: Guard-zone speed cap from the bow beams, beneath the policy (``sim_service.governor``).
    governor: GovernorConfig = Field(default_factory=GovernorConfig)
    world_dir: Path | None = None
    #: Compute ``shortest_path_m`` at episode end (a few ms; training may switch it off).
    compute_shortest_path: bool = True
    #: Put the refresh frame's ground truth in ``info`` when a source is set (evaluation's STA).
    truth_in_info: bool = True

    @field_validator("tasks")
    @classmethod
    def _tasks(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        bad = [t for t in value if t not in (1, 2, 3)]
        if bad:
            raise ValueError(f"tasks {bad} unknown: use 1, 2 or 3")
        return value

    @field_validator("distractors")
    @classmethod
    def _distractors(cls, value: str) -> str:
        if value not in DISTRACTOR_SETS:
            raise ValueError(f"distractors {value!r} unknown: use one of {list(DISTRACTOR_SETS)}")
        return value

    @field_validator("image_size")
    @classmethod
    def _image_size(cls, value: tuple[int, int]) -> tuple[int, int]:
        if not all(8 <= v <= 1024 for v in value):
            raise ValueError(f"image_size {value}: each side must be 8..1024 px")
        return value


class HarbourEnv(gym.Env):
    """ASV target approach in the harbour; see the module docstring for spaces, rewards and ends.

    Args:
        config: Environment configuration (default ``EnvConfig()``).
        target_source: Produces z_t; ``None`` gives the null z_t (No-Target / Vision-Only).
        render_mode: ``"rgb_array"`` or None.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: EnvConfig | None = None,
        target_source: TargetStateSource | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.config = config or EnvConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode {render_mode!r} unknown: use 'rgb_array' or None")
        self.render_mode = render_mode
        self.target_source = target_source
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        low, high = o_env_bounds()
        state_space = spaces.Box(low, high, dtype=np.float32)
        if self.config.observation == "vector":
            z_low, z_high = -np.ones(Z_DIM, np.float32), np.ones(Z_DIM, np.float32)
            self.observation_space = spaces.Box(
                np.concatenate([low, z_low]), np.concatenate([high, z_high]), dtype=np.float32
            )
        else:
            width, height = self.config.image_size
            self.observation_space = spaces.Dict(
                {"state": state_space, "image": spaces.Box(0, 255, (3, height, width), np.uint8)}
            )
        self.dynamics = ASVDynamics(self.config.dynamics)
        governor = self.config.governor
        self._bow_beams = bow_beams(beam_angles(self.config.sensor), governor) if governor.enabled else None
        self.scene: Scene | None = None
        self.trajectory: list[tuple[float, float]] = []
        self._renderers: dict[tuple[int, int], Any] = {}
        self._done = True

    # ----------------------------------------------------------------- episode set-up
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - RESET_OPTIONS)
        if unknown:
            raise ConfigError(f"reset options {unknown} unknown: use {sorted(RESET_OPTIONS)}")
        cfg = self.config
        task = int(options.get("task") or cfg.tasks[int(self.np_random.integers(len(cfg.tasks)))])
        # without a seed, the episode is a training one: drawn from the training range only
        scene_seed = int(seed) if seed is not None else seeds.draw_training_seed(self.np_random)
        self.scene = scene = build_scene(
            task,
            str(options.get("layout") or cfg.layout),
            str(options.get("distractors") or cfg.distractors),
            scene_seed,
            cfg.world_dir,
            cfg.protocol,
        )
        self.episode_seed = scene_seed
        self.description = str(options.get("description") or scene.descriptions["seen"])
        start = tuple(float(v) for v in options.get("start", scene.start_pose))
        if len(start) != 3 or not all(math.isfinite(v) for v in start):
            raise InputError(
                f"reset option start = {options.get('start')!r}: expected finite (east, north, heading)"
            )
        self.dynamics.reset(start, seed=scene_seed, disturbance=scene.disturbance)
        self._start_pose = start
        self._field = self._obstacle_field(scene)
        self._target = scene.target()
        self._target_index = self._field.index(self._target.id)
        self._candidates = [(self._field.index(c), scene.get(c).standoff_m, c) for c in scene.candidate_ids]
        self._not_target = np.ones(len(self._field.owners), dtype=bool)
        self._not_target[self._target_index] = False
        # What the proximity penalty subtracts from each clearance: a candidate's stand-off, if asked.
        keep_out_m = np.zeros(len(self._field.owners))
        if cfg.reward.proximity_to_standoff:
            for index, standoff, _ in self._candidates:
                keep_out_m[index] = standoff
        self._keep_out_m = keep_out_m[self._not_target]
        self._limit = cfg.max_episode_steps
        self._step = 0
        self._path_length = 0.0
        self._previous_action = (0.0, 0.0)
        self.trajectory = [(start[0], start[1])]
        self._done = False
        self._probe = self._field.probe(*self.dynamics.state.pose)
        blocked, _, hit = self._outcome()
        if blocked in ("collision", "out_of_bounds"):
            where = f"touches {hit}" if hit else "is outside the water bounds"
            error = InputError if "start" in options else ConfigError
            raise error(f"start pose {start} of layout {scene.layout} {where}: choose a pose in open water")
        self._distance = self._region_distance()
        if self.target_source is not None:
            self.target_source.reset(self.description, scene_seed)
        self._z = null_target_state()
        self._image: np.ndarray | None = None
        info = self._info(refreshed=self._refresh())
        return self._observation(), info

    def _obstacle_field(self, scene: Scene) -> ObstacleField:
        static = [(Owner(s.id, "structure"), s.geometry) for s in scene.structures]
        static += [(Owner(o.id, "object"), o.footprint(0.0)) for o in scene.objects if not o.moving]
        moving = [(Owner(o.id, "object"), o.outline_world) for o in scene.objects if o.moving]
        return ObstacleField(static, scene.water_polygon, moving, self.config.sensor)

    # ----------------------------------------------------------------- stepping
    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self.scene is None or self._done:
            raise InputError("step() called without an active episode: call reset() first")
        delta, v_cmd = validate_action(action)  # InputError on NaN, inf or out of range
        if self._bow_beams is not None:
            v_cmd = govern_v_cmd(
                v_cmd,
                self._probe.ranges_m[self._bow_beams],
                self.config.governor,
                self.config.dynamics.vessel.max_speed_mps,
            )
        self._previous_action = (delta, v_cmd)  # as applied: o_env shows the governed command
        state = self.dynamics.step_validated(*self._previous_action)
        self._step += 1
        east, north, heading = state.pose
        last = self.trajectory[-1]
        self._path_length += math.hypot(east - last[0], north - last[1])
        self.trajectory.append((east, north))
        self._field.update(state.time_s)
        self._probe = probe = self._field.probe(east, north, heading)
        previous_distance, self._distance = self._distance, self._region_distance()
        outcome, wrong_id, collision_id = self._outcome()
        terminated = outcome is not None
        truncated = not terminated and self._step >= self._limit
        if truncated:
            outcome = "timeout"
        target_e, target_n = self._target.position(state.time_s)
        bearing_error = wrap_angle(math.atan2(target_n - north, target_e - east) - heading)
        clearance = float((probe.clearance_m[self._not_target] - self._keep_out_m).min())
        terms: RewardTerms = step_reward(
            self.config.reward,
            previous_distance_m=previous_distance,
            distance_m=self._distance,
            bearing_error_rad=bearing_error,
            clearance_m=clearance,
            surge_mps=state.surge_mps,
            max_speed_mps=self.config.dynamics.vessel.max_speed_mps,
            outcome=outcome if terminated else None,
        )
        refreshed = self._step % self.config.refresh_interval == 0
        if refreshed:
            self._refresh()
        elif self.target_source is not None:
            self._z = self._checked_z(self.target_source.tick())
        info = self._info(refreshed=refreshed)
        info["reward_terms"] = terms.as_dict()
        if outcome is not None:
            self._done = True
            info.update(self._end_info(outcome, wrong_id, collision_id))
        return self._observation(), float(terms.total), terminated, truncated, info

    def _region_distance(self) -> float:
        """Distance (m) from the hull centre to the target's stand-off region (0 inside)."""
        return max(0.0, float(self._probe.clearance_m[self._target_index]) - self._target.standoff_m)

    def _outcome(self) -> tuple[str | None, str | None, str | None]:
        probe = self._probe
        radius = self.config.dynamics.vessel.collision_radius_m
        obstacle = np.flatnonzero(self._field.obstacle_mask & (probe.clearance_m < radius))
        if len(obstacle):
            hit = obstacle[np.argmin(probe.clearance_m[obstacle])]
            return "collision", None, self._field.owners[hit].id
        # Depth inside each stand-off region; the deepest entered region decides.
        depth = self._target.standoff_m - float(probe.clearance_m[self._target_index])
        wrong = [(standoff - float(probe.clearance_m[i]), cid) for i, standoff, cid in self._candidates]
        wrong = [w for w in wrong if w[0] >= 0.0]
        if wrong and max(wrong)[0] > depth:
            return "wrong_target", max(wrong)[1], None
        if depth >= 0.0:
            return "success", None, None
        if not probe.in_water:
            return "out_of_bounds", None, None
        return None, None, None

    def _end_info(self, outcome: str, wrong_id: str | None, collision_id: str | None) -> dict[str, Any]:
        assert self.scene is not None
        shortest = math.nan
        if self.config.compute_shortest_path:
            start = self.trajectory[0]
            shortest = shortest_path_m(self.scene, start, self.config.dynamics.vessel.collision_radius_m)
        return {
            "outcome": outcome,
            "wrong_target_id": wrong_id,
            "collision_id": collision_id,
            "path_length_m": self._path_length,
            "shortest_path_m": shortest,
            "completion_time_s": self.dynamics.state.time_s,
            "steps": self._step,
            **self.scene_record(),
        }

    def scene_record(self) -> dict[str, Any]:
        """The episode's scene as placed: protocol, start pose, object id -> [east_m, north_m,
        heading_rad] at t = 0, and the drawn current and wind drift (east, north m/s)."""
        assert self.scene is not None
        return {
            "protocol": self.scene.protocol,
            "start_pose": [round(float(v), 3) for v in self._start_pose],
            "placements": self.scene.placements(),
            "current_mps": [round(v, 4) for v in self.dynamics.current_mps],
            "wind_drift_mps": [round(v, 4) for v in self.dynamics.wind_drift_mps],
        }

    # ----------------------------------------------------------------- target state and camera
    def _renderer(self, width: int, height: int) -> Any:
        key = (int(width), int(height))
        if key not in self._renderers:
            from sim_service.render import Renderer

            camera = self.config.camera.model_copy(update={"width": key[0], "height": key[1]})
            self._renderers[key] = Renderer(camera)
        return self._renderers[key]

    def _checked_z(self, z: Any) -> np.ndarray:
        out = np.asarray(z, dtype=np.float32).reshape(-1)
        if out.shape != (Z_DIM,) or not np.all(np.isfinite(out)):
            raise InputError(
                f"target source returned z_t {np.asarray(z).tolist()}: need {Z_DIM} finite values"
            )
        return np.clip(out, -1.0, 1.0)

    def _refresh(self) -> bool:
        """A refresh step: render what is needed, ask the source for z_t, refresh the image obs."""
        assert self.scene is not None
        pose, t = self.dynamics.state.pose, self.dynamics.state.time_s
        self._refresh_truth = None
        source = self.target_source
        frame = None
        if source is not None:
            truth = None
            wants_truth = source.privileged or self.config.truth_in_info
            if source.frame_size is not None and wants_truth:
                frame, truth = self._renderer(*source.frame_size).render(self.scene, pose, t)
            elif source.frame_size is not None:
                frame = self._renderer(*source.frame_size).frame(self.scene, pose, t)
            elif wants_truth:
                camera = self.config.camera
                # A privileged source reads the target alone; the full truth only when info carries it.
                only = None if self.config.truth_in_info else self.scene.target_id
                truth = self._renderer(camera.width, camera.height).truth_only(self.scene, pose, t, only)
            self._z = self._checked_z(source.refresh(frame, truth if source.privileged else None))
            self._refresh_truth = truth if self.config.truth_in_info else None
        if self.config.observation == "image":
            width, height = self.config.image_size
            if frame is None or frame.shape[:2] != (height, width):
                frame = self._renderer(width, height).frame(self.scene, pose, t)
            self._image = np.ascontiguousarray(frame.transpose(2, 0, 1))
        return True

    @property
    def elapsed_steps(self) -> int:
        """Steps taken in the current episode."""
        return self._step

    def o_env(self) -> np.ndarray:
        """The current o_env (float32, ``O_ENV_DIM``); the service publishes exactly this."""
        s = self.dynamics.state
        v = self.config.dynamics.vessel
        return build_o_env(
            s.surge_mps,
            s.sway_mps,
            s.yaw_rate_rps,
            self._previous_action,
            self._probe.ranges_m,
            v.max_speed_mps,
            v.max_yaw_rate_rps,
            self.config.sensor.max_range_m,
        )

    def _observation(self) -> Any:
        o_env = self.o_env()
        if self.config.observation == "vector":
            return np.concatenate([o_env, self._z]).astype(np.float32, copy=False)
        # A fresh copy per call: callers keep observations (gymnasium's checker insists).
        assert self._image is not None
        return {"state": o_env, "image": self._image.copy()}

    def _info(self, refreshed: bool) -> dict[str, Any]:
        assert self.scene is not None
        s = self.dynamics.state
        info: dict[str, Any] = {
            "task": self.scene.task,
            "description": self.description,
            "target_id": self.scene.target_id,
            "step": self._step,
            "sim_time_s": s.time_s,
            "pose": s.pose,
            "z_t": self._z.tolist(),
            "refreshed": refreshed,
        }
        if refreshed and self._refresh_truth is not None:
            info["refresh_truth"] = self._refresh_truth
        return info

    def render_camera(self, width: int | None = None, height: int | None = None) -> tuple[np.ndarray, Any]:
        """Frame (HxWx3 uint8 RGB) and FrameTruth of the onboard camera at the current pose."""
        if self.scene is None:
            raise InputError("render_camera() needs an episode: call reset() first")
        camera = self.config.camera
        renderer = self._renderer(width or camera.width, height or camera.height)
        return renderer.render(self.scene, self.dynamics.state.pose, self.dynamics.state.time_s)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.scene is None:
            return None
        return self.render_camera()[0]
