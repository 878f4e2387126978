"""Scripted policies with the PPO policies' ``predict`` interface.

* :class:`ScriptedPolicy` turns toward the grounded box centre in z_t and slows as the box grows;
  with no target it turns slowly to search. It is not one of the paper's methods: it exercises the
  evaluation pipeline (real environment, real grounding) where trained checkpoints are not at
  hand, e.g. in tests (policy factory ``sgnav.evaluation.scripted:load``).
* The blind baselines of Exp 1, 3 and 4, which observe nothing: :class:`TapePolicy` (method
  ``tape``) replays the best fixed action sequence of the episode's task and layout, built once
  from the nominal ``paper`` scene by a ground-truth pursuit controller (:func:`build_tape`), as a
  policy that memorised the paper's scenes would; :class:`RandomPolicy` (``random``) draws uniform
  actions from a generator seeded per episode. A benchmark that either passes measures a route,
  not grounding. The evaluation tells them the episode's task, layout and seed through
  ``begin_episode`` before it starts.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.target_state import Z_DIM, TargetState
from sim_service import seeds

#: Yaw command per unit of horizontal image offset of the box centre (offset in [-0.5, 0.5]).
STEER_GAIN = 2.5
#: Forward command while the target is seen, and while searching.
CRUISE = 0.7
SEARCH_SPEED = 0.3
#: Yaw command while searching (positive: to port).
SEARCH_TURN = 0.35


class ScriptedPolicy:
    """Deterministic steering on z_t; ``predict`` returns ``(action [delta, v_cmd], None)``."""

    def __init__(self, method: str = "sgnav", seed: int = 0) -> None:
        self.method = method
        self.seed = seed

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        if isinstance(observation, dict):  # image observation: no z_t, search only
            state = TargetState.null()
        else:
            state = TargetState.from_vector(np.asarray(observation, dtype=np.float32)[-Z_DIM:])
        if state.is_valid:
            # box right of centre: turn starboard
            delta = float(np.clip(-STEER_GAIN * (state.x - 0.5), -1.0, 1.0))
            speed = CRUISE * (1.0 - min(0.6, 4.0 * state.rho))
            return np.array([delta, speed], dtype=np.float32), None
        return np.array([SEARCH_TURN, SEARCH_SPEED], dtype=np.float32), None


def load(method: str, seed: int, checkpoint_dir: Path | None = None) -> ScriptedPolicy:
    """Policy factory with the signature of ``control_client.policies.load_policy``."""
    return ScriptedPolicy(method, seed)


# --------------------------------------------------------------------------- blind baselines
#: Seed of the nominal ``paper`` scene a tape is built on, and the base of the ``paper`` seeds its
#: candidates are scored on (``TAPE_SEED_BASE + 1 ..``): the tape range of ``sim_service.seeds``.
TAPE_SEED_BASE = seeds.TAPE.start
#: ``paper`` episodes each candidate tape is replayed on to pick the best one.
TAPE_SELECTION_EPISODES = 8
#: Candidate tapes: (path clearance m, look-ahead m, cruise v_cmd) of the ground-truth pursuit
#: controller that records them on the nominal scene.
TAPE_CANDIDATES: tuple[tuple[float, float, float], ...] = (
    (1.5, 4.0, 0.8),
    (2.0, 6.0, 1.0),
    (2.5, 5.0, 0.6),
    (3.0, 8.0, 1.0),
)
#: Heading error (rad) -> yaw command gain of the pursuit controller.
PURSUIT_GAIN = 2.0
#: Once a tape has run out it goes on straight at its last speed for this many steps (a jittered
#: start can leave the recorded route just short of the region), then stops.
TAPE_COAST_STEPS = 40
STOP = (0.0, 0.0)
#: Named stream of the random baseline's generator.
_RANDOM_STREAM = 0x52414E44


@dataclass(frozen=True)
class Tape:
    """A fixed action sequence and how it was chosen."""

    actions: np.ndarray  # (steps, 2) float32
    params: tuple[float, float, float]
    nominal_outcome: str
    selection_successes: int
    selection_episodes: int


def _pursuit_actions(env: Any, clearance_m: float, lookahead_m: float, cruise: float) -> tuple[list, str]:
    """Drive the reset ``env`` along the shortest path at ``clearance_m`` with pure pursuit on the
    true pose; the actions taken and the outcome."""
    import shapely
    from shapely.geometry import LineString, Point

    from sim_service.dynamics import wrap_angle
    from sim_service.paths import scene_free_space, shortest_path

    scene = env.unwrapped.scene
    start = tuple(float(v) for v in env.unwrapped.dynamics.state.pose[:2])
    free, goal = scene_free_space(scene, clearance_m)
    # Only the goal's area: an intersection can leave stray points and lines beside it.
    reachable = [g for g in shapely.get_parts(goal.intersection(free)) if g.geom_type == "Polygon"]
    if not reachable:
        return [], "no_path"
    length, points = shortest_path(free, start, shapely.union_all(reachable).buffer(-0.01))
    if not points or not math.isfinite(length):
        return [], "no_path"
    # On past the region's edge toward the target's centre: the deepest entry, whatever the jitter.
    points = [*points, tuple(float(v) for v in scene.target().position(0.0))]
    path = LineString(points)
    actions: list[tuple[float, float]] = []
    progress = 0.0
    while True:
        east, north, heading = env.unwrapped.dynamics.state.pose
        progress = max(progress, path.project(Point(east, north)))
        aim = path.interpolate(min(path.length, progress + lookahead_m))
        error = wrap_angle(math.atan2(aim.y - north, aim.x - east) - heading)
        delta = float(np.clip(PURSUIT_GAIN * error, -1.0, 1.0))
        speed = float(cruise * max(0.25, math.cos(error)))
        actions.append((delta, speed))
        _, _, terminated, truncated, info = env.step(np.array([delta, speed], dtype=np.float32))
        if terminated or truncated:
            return actions, str(info.get("outcome"))


def _replay(env: Any, actions: np.ndarray, seed: int, options: dict) -> tuple[str, int]:
    env.reset(seed=seed, options=options)
    step = 0
    while True:
        action = actions[step] if step < len(actions) else np.array(STOP, dtype=np.float32)
        step += 1
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return str(info.get("outcome")), step


@functools.lru_cache(maxsize=32)
def build_tape(task: int, layout: str, distractors: str = "none", world_dir: str | None = None) -> Tape:
    """The best fixed action sequence for ``task`` in ``layout`` (with ``distractors``), as a
    policy that memorised the ``paper`` protocol would play it.

    Each candidate of :data:`TAPE_CANDIDATES` is recorded by a ground-truth pursuit controller
    along the shortest path of the nominal ``paper`` scene (seed :data:`TAPE_SEED_BASE`), then
    replayed open-loop on :data:`TAPE_SELECTION_EPISODES` further ``paper`` episodes; the tape with
    the most successes there (then: success on the nominal scene, then the fewest steps) is the
    one played. Deterministic: the same scene files give the same tape.
    """
    from sim_service.env import EnvConfig, HarbourEnv

    config = EnvConfig(
        protocol="paper",
        layout=layout,
        tasks=(int(task),),
        distractors=distractors,
        world_dir=Path(world_dir) if world_dir else None,
        compute_shortest_path=False,
        truth_in_info=False,
    )
    env = HarbourEnv(config)
    options = {"task": int(task), "layout": layout, "distractors": distractors}
    scored = []
    try:
        for index, params in enumerate(TAPE_CANDIDATES):
            env.reset(seed=TAPE_SEED_BASE, options=options)
            actions, outcome = _pursuit_actions(env, *params)
            if not actions:
                continue
            coast = [(0.0, actions[-1][1])] * TAPE_COAST_STEPS
            tape = np.asarray([*actions, *coast], dtype=np.float32)
            wins = sum(
                _replay(env, tape, TAPE_SEED_BASE + 1 + i, options)[0] == "success"
                for i in range(TAPE_SELECTION_EPISODES)
            )
            scored.append(((wins, outcome == "success", -len(tape), -index), tape, params, outcome, wins))
    finally:
        env.close()
    if not scored:
        return Tape(np.zeros((0, 2), np.float32), TAPE_CANDIDATES[0], "no_path", 0, TAPE_SELECTION_EPISODES)
    _, tape, params, outcome, wins = max(scored, key=lambda item: item[0])
    return Tape(tape, params, outcome, wins, TAPE_SELECTION_EPISODES)


class TapePolicy:
    """Blind: plays the episode's task and layout's tape step by step, whatever it observes."""

    def __init__(self, seed: int = 0, world_dir: Path | None = None) -> None:
        self.seed = seed
        self.world_dir = str(world_dir) if world_dir else None
        self._tape = np.zeros((0, 2), np.float32)
        self._step = 0

    def begin_episode(self, task: int, layout: str, distractors: str, episode_seed: int) -> None:
        self._tape = build_tape(int(task), layout, distractors, self.world_dir).actions
        self._step = 0

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        step, self._step = self._step, self._step + 1
        if step < len(self._tape):
            return self._tape[step].copy(), None
        return np.array(STOP, dtype=np.float32), None


class RandomPolicy:
    """Blind: uniform actions in [-1, 1]^2, from a generator seeded by policy and episode seed."""

    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self._rng = np.random.default_rng([_RANDOM_STREAM, seed])

    def begin_episode(self, task: int, layout: str, distractors: str, episode_seed: int) -> None:
        self._rng = np.random.default_rng([_RANDOM_STREAM, int(self.seed), int(episode_seed)])

    def predict(self, observation: Any, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return self._rng.uniform(-1.0, 1.0, size=2).astype(np.float32), None


def baseline(method: str, seed: int, world_dir: Path | None = None) -> TapePolicy | RandomPolicy:
    """The blind baseline ``tape`` or ``random`` for policy seed ``seed``."""
    if method == "tape":
        return TapePolicy(seed, world_dir)
    if method == "random":
        return RandomPolicy(seed)
    raise ValueError(f"{method!r} is not a blind baseline: use tape or random")
