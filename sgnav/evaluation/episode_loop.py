"""Running one evaluation episode and turning it into an :class:`EpisodeRecord`.

:class:`EpisodeRunner` owns one process's grounders (one per grounding variant, models load once),
policies (one per method and seed) and environments, and runs episodes with the deterministic
policy, as paper section 4.2 prescribes. Ground truth (``info["refresh_truth"]``, the scene) is read
here only to score the episode; the policy sees nothing but its observation. The blind baselines
(``tape``, ``random``: :mod:`sgnav.evaluation.scripted`) run in the No-Target environment (no
target state, no rendering) and are told the episode's task, layout and seed before it starts.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from services.errors import ConfigError
from services.files import file_digest
from services.geometry import iou
from sgnav.evaluation.episodes import (
    BoxPx,
    DistractorRef,
    EpisodeRecord,
    RefreshRecord,
    box_from_z,
    identify,
)
from sgnav.evaluation.experiments import SCRIPTED_METHODS, VARIANTS, Cell
from sim_service import seeds
from sim_service.rollout import EpisodeSummary, deterministic, rollout
from sim_service.world_data import ROUND_CATEGORIES

#: Evaluation episode seeds (``sim_service.seeds.EVALUATION``, apart from every trained use): episode
#: ``i`` of policy seed ``s`` is seeded ``EVAL_SEED_BASE + EVAL_SEED_STRIDE * s + i`` for every method
#: and task, so all methods meet the same scenes.
EVAL_SEED_BASE = seeds.EVALUATION.start
EVAL_SEED_STRIDE = seeds.EVALUATION_STRIDE
#: Policy seeds whose episodes stay inside the evaluation range (``parse_seeds`` refuses others).
MAX_POLICY_SEED = seeds.MAX_EVALUATION_POLICY_SEED
#: Default policy loader, ``module:function(method, seed, checkpoint_dir)``.
DEFAULT_POLICY_FACTORY = "control_client.policies:load_policy"
#: Camera size (width, height) of a recorded episode (``sgnav eval --record-gallery``), as the demo's video.
RECORD_FRAME_SIZE: tuple[int, int] = (640, 480)
#: Distractor kinds encoded in Exp-3 distractor ids ``distractor_<kind>_<colour>_<category>``.
_DISTRACTOR_PREFIX = "distractor_"


def episode_seed(policy_seed: int, index: int) -> int:
    """The reset seed of evaluation episode ``index`` for policy seed ``policy_seed``."""
    if not 0 <= index < EVAL_SEED_STRIDE:
        raise ConfigError(f"--episodes: at most {EVAL_SEED_STRIDE} episodes per seed, got index {index}")
    if not 0 <= policy_seed <= MAX_POLICY_SEED:
        raise ConfigError(f"--seeds: policy seeds 0..{MAX_POLICY_SEED}, got {policy_seed}")
    return EVAL_SEED_BASE + EVAL_SEED_STRIDE * int(policy_seed) + int(index)


def load_factory(spec: str) -> Callable[..., Any]:
    """Import ``module:attribute`` (the policy factory)."""
    module_name, _, attribute = spec.partition(":")
    try:
        return getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError, ValueError):
        raise ConfigError(
            f"policy factory {spec!r} cannot be imported: use 'package.module:function'"
        ) from None


@functools.lru_cache(maxsize=1)
def _tasks_file() -> Any:
    from services.config import load_file
    from sim_service.world_data import DATA_DIR, TasksFile

    return load_file(TasksFile, DATA_DIR / "tasks.yaml")


def instruction(task: int, kind: str) -> str:
    """The sentence of paper Table 5 for ``task`` and instruction type ``kind`` (sim_service data)."""
    instructions = _tasks_file().tasks[int(task)].instructions
    try:
        return str(getattr(instructions, kind))
    except AttributeError:
        raise ConfigError(
            f"instruction type {kind!r} is unknown: use seen, synonym, attribute, context or long"
        ) from None


def object_kind(category: str) -> str:
    """The kind of object a category is: ``mark`` (buoys and other round navigation marks) or
    ``vessel``."""
    return "mark" if category in ROUND_CATEGORIES else "vessel"


def distractor_refs(scene: Any) -> list[DistractorRef]:
    """The episode's distractors, with their kind: every non-instructed candidate (the Exp-3
    distractors by type, the other task targets), then the instructed target's look-alikes among
    the remaining objects: those of the target's colour or of its kind of object (a mark for a
    mark, a vessel for a vessel; the same category is the same kind)."""
    refs = []
    candidates = set(scene.candidate_ids)
    for object_id in scene.candidate_ids:
        if object_id == scene.target_id:
            continue
        kind = "other_target"
        if object_id.startswith(_DISTRACTOR_PREFIX):
            kind = object_id[len(_DISTRACTOR_PREFIX) :].split("_", 1)[0]
        refs.append(DistractorRef(id=object_id, kind=kind))
    target = scene.target()
    for obj in scene.objects:
        if obj.id in candidates or obj.id == target.id:
            continue
        if obj.colour == target.colour or object_kind(obj.category) == object_kind(target.category):
            refs.append(DistractorRef(id=obj.id, kind="lookalike"))
    return refs


class RecordingGrounder:
    """Wraps a ``Grounder`` and keeps its last result (and, when capturing, every frame).

    The wrapped grounder does all the work; this only observes, so scores are unchanged.
    """

    def __init__(self, grounder: Any) -> None:
        self._grounder = grounder
        self.last: Any = None
        self.capture = False
        self.frames: list[tuple[int, np.ndarray, Any]] = []
        self.step = 0

    def ground(self, image: np.ndarray, description: str, session: str | None = None) -> Any:
        result = self._grounder.ground(image, description, session=session)
        self.last = result
        if self.capture:
            self.frames.append((self.step, np.array(image, copy=True), result))
        return result

    def __getattr__(self, name: str) -> Any:
        return getattr(self._grounder, name)


@functools.lru_cache(maxsize=64)
def _file_label(path: Path) -> str:
    """``sha256:<16 hex>`` of a file's bytes, or ``missing:<name>``."""
    if not path.is_file():
        return f"missing:{path.name}"
    return file_digest(path)


#: Decimals of the pixel boxes, IoUs and fractions kept in the records.
BOX_DECIMALS = 2
RATIO_DECIMALS = 4


def _rounded(box: Any) -> BoxPx:
    x1, y1, x2, y2 = (round(float(v), BOX_DECIMALS) for v in box)
    return (x1, y1, x2, y2)


def _scaled(box: Any, from_wh: tuple[int, int], to_wh: tuple[int, int]) -> BoxPx:
    sx, sy = to_wh[0] / from_wh[0], to_wh[1] / from_wh[1]
    x1, y1, x2, y2 = (float(v) for v in box)
    return _rounded((x1 * sx, y1 * sy, x2 * sx, y2 * sy))


def refresh_record(step: int, info: dict, result: Any, target_id: str) -> RefreshRecord | None:
    """Score one refresh step: the grounded box (from ``result`` or a fresh z_t) against the truth."""
    truth = info.get("refresh_truth")
    if truth is None:
        return None
    size = (int(truth.width), int(truth.height))
    box: BoxPx | None = None
    phrase = score = None
    if result is not None:
        if result.target is not None:
            box = _scaled(result.target.box, (result.image.width, result.image.height), size)
            phrase, score = result.target.phrase, float(result.target.score)
    elif info.get("z_t") is not None:
        box = box_from_z(info["z_t"], *size)
        box = _rounded(box) if box is not None else None
    boxes = {o.id: (tuple(map(float, o.box)) if o.box is not None else None) for o in truth.objects}
    target = next((o for o in truth.objects if o.id == target_id), None)
    target_box = boxes.get(target_id)
    fraction = float(min(1.0, max(0.0, target.visible_fraction))) if target else 0.0
    return RefreshRecord(
        step=step,
        grounded_box=box,
        phrase=phrase,
        score=round(score, RATIO_DECIMALS) if score is not None else None,
        target_box=target_box,
        target_visible_fraction=round(fraction, RATIO_DECIMALS),
        matched_id=identify(box, boxes, target_id),
        iou=None if box is None or target_box is None else round(iou(box, target_box), RATIO_DECIMALS),
    )


def _pair(values: Any) -> tuple[float, float] | None:
    return None if values is None else (float(values[0]), float(values[1]))


@dataclass
class EpisodeOutput:
    """A finished episode: its record, and what runtime and the gallery need."""

    record: EpisodeRecord
    policy_ms: list[float] = field(default_factory=list)
    timings_ms: list[dict[str, float]] = field(default_factory=list)
    frames: list[tuple[int, np.ndarray, Any]] = field(default_factory=list)


class EpisodeRunner:
    """Runs evaluation episodes in one process, caching grounders, policies and environments.

    Args:
        backend: Grounding backend (``lite`` or ``hf``).
        grounding_config: Optional ``GroundingConfig`` YAML; each variant overrides its switches.
        checkpoint_dir: Where the policies live (None: the shipped set trained on ``protocol``).
        policy_factory: ``module:function(method, seed, checkpoint_dir)`` returning a policy with
            ``predict(obs, deterministic=True) -> (action, state)`` (the blind baselines ``tape`` and
            ``random`` always come from :mod:`sgnav.evaluation.scripted`).
        max_episode_steps: Step limit of every episode (None: the environment's default).
        protocol: Scene protocol of every episode: ``paper`` or ``randomised`` (``sim_service.world``).
    """

    def __init__(
        self,
        backend: str = "lite",
        grounding_config: Path | None = None,
        checkpoint_dir: Path | None = None,
        policy_factory: str = DEFAULT_POLICY_FACTORY,
        max_episode_steps: int | None = None,
        protocol: str = "paper",
    ) -> None:
        from sim_service.world_data import PROTOCOLS

        if protocol not in PROTOCOLS:
            raise ConfigError(f"--protocol {protocol!r} is unknown: use one of {', '.join(PROTOCOLS)}")
        self.backend = backend
        self.protocol = protocol
        #: ``EnvConfig`` overrides of every environment (the protocol; a shorter step limit for
        #: quick runs).
        self.env_overrides: dict[str, Any] = {"protocol": protocol}
        if max_episode_steps is not None:
            self.env_overrides["max_episode_steps"] = int(max_episode_steps)
        self.grounding_config = grounding_config
        from control_client.policies import observation_settings, shipped_checkpoint_dir

        #: Policies trained on the protocol under evaluation, unless a directory is given.
        self.checkpoint_dir = (
            Path(checkpoint_dir) if checkpoint_dir is not None else shipped_checkpoint_dir(protocol)
        )
        # The environments sense as the policies were trained to (a set's range sensor, camera...).
        self.env_overrides.update(observation_settings(self.checkpoint_dir))
        self.policy_factory = policy_factory
        self._grounders: dict[str, RecordingGrounder] = {}
        self._policies: dict[tuple[str, int], Any] = {}
        self._envs: dict[tuple[str, int, str], Any] = {}
        self._labels: dict[tuple[str, int], str] = {}

    # ------------------------------------------------------------------ shared components
    def grounding(self, variant: str) -> Any:
        """The ``GroundingConfig`` of ``variant`` (Exp-5 switches applied)."""
        from grounding_service.config import CameraCalibration, GroundingConfig
        from services.config import load_file

        base = (
            load_file(GroundingConfig, self.grounding_config) if self.grounding_config else GroundingConfig()
        )
        update: dict[str, Any] = {"backend": self.backend, **VARIANTS[variant]}
        camera = self.env_overrides.get("camera")
        if camera is not None and base.camera is not None:
            # The vehicle knows its own camera: a set trained through another grounds with its calibration
            # (the run records' camera settings, of which the calibration takes its own fields).
            calibration = {k: v for k, v in camera.items() if k in CameraCalibration.model_fields}
            update["camera"] = base.camera.model_copy(update=calibration)
        return base.model_copy(update=update)

    def weights_label(self, variant: str) -> str:
        """What identifies the grounding weights: the lite crop model's sha256 prefix (hf: its ids)."""
        config = self.grounding(variant)
        if config.backend != "lite":
            return f"hf:{config.hf.detector}"
        return _file_label(Path(config.lite.weights))

    def grounder(self, variant: str) -> RecordingGrounder:
        if variant not in self._grounders:
            from grounding_service.pipeline import Grounder

            self._grounders[variant] = RecordingGrounder(Grounder(self.grounding(variant)))
        return self._grounders[variant]

    def world_label(self, layout: str, distractors: str) -> str:
        """What identifies the scene files a cell's episodes are built from (``sha256:<16 hex>``):
        ``sim_service.world_data.scene_files`` of the layout, distractor set and this runner's
        protocol (layout, tasks and appearance files; the distractor file when the cell has
        distractors; ``randomised.yaml`` under the randomised protocol). A resumed run whose scene
        data changed starts those cells again instead of mixing worlds."""
        from sim_service.world_data import scene_files

        files = scene_files(layout, distractors, self.protocol, self.env_overrides.get("world_dir"))
        return "sha256:" + hashlib.sha256("".join(_file_label(f) for f in files).encode()).hexdigest()[:16]

    def cell_key(self, cell: Cell, seed: int) -> str:
        """The key of a cell's episodes for one policy seed: everything that defines them (the
        cell's episode fields, protocol, policy, grounding and its weights, policy factory,
        environment overrides, scene files). A resumed run never mixes episodes of two keys."""
        from sgnav.evaluation.episodes import cell_key

        grounding = self.grounding(cell.variant).model_dump(mode="json") if cell.uses_grounding else None
        if grounding is not None:
            # the weights count by content (``weights``), not by where the checkout lies
            grounding["lite"].pop("weights", None)
        return cell_key(
            **cell.episode_fields(),
            protocol=self.protocol,
            seed=seed,
            checkpoint=self.checkpoint_label(cell.method, seed),
            grounding=grounding,
            weights=self.weights_label(cell.variant) if cell.uses_grounding else None,
            factory=None if cell.scripted else self.policy_factory,
            env=self.env_overrides,
            world=self.world_label(cell.layout, cell.distractors),
        )

    def cell_folder(self, cell: Cell, seed: int) -> str:
        """The store folder (and records file name) of a cell's episodes for one policy seed."""
        return (
            f"{self.protocol}-{cell.method_id}-t{cell.task}-{cell.layout}-{cell.distractors}-"
            f"{cell.instruction_type}-s{seed}-{self.cell_key(cell, seed)}"
        )

    def policy(self, method: str, seed: int) -> Any:
        if (method, seed) not in self._policies:
            if method in SCRIPTED_METHODS:
                from sgnav.evaluation.scripted import baseline

                self._policies[(method, seed)] = baseline(method, seed, self.env_overrides.get("world_dir"))
            else:
                factory = load_factory(self.policy_factory)
                self._policies[(method, seed)] = factory(method, seed, self.checkpoint_dir)
        return self._policies[(method, seed)]

    def checkpoint_label(self, method: str, seed: int) -> str:
        """What identifies the policy: its checkpoint's sha256 prefix, or the factory name."""
        if (method, seed) not in self._labels:
            self._labels[(method, seed)] = self._checkpoint_label(method, seed)
        return self._labels[(method, seed)]

    def _checkpoint_label(self, method: str, seed: int) -> str:
        if method in SCRIPTED_METHODS:  # no checkpoint: the code that builds and runs it
            from sgnav.evaluation import scripted

            return f"scripted:{method}:" + _file_label(Path(scripted.__file__))
        if self.policy_factory != DEFAULT_POLICY_FACTORY:
            return f"factory:{self.policy_factory}"
        from control_client.policies import checkpoint_path

        return _file_label(checkpoint_path(method, seed, self.checkpoint_dir))

    def env(self, cell: Cell, seed: int) -> tuple[Any, RecordingGrounder | None]:
        from training.ppo.envs import make_env

        key = (cell.method, seed, cell.variant)
        grounder = self.grounder(cell.variant) if cell.uses_grounding else None
        if key not in self._envs:
            method = "no_target" if cell.scripted else cell.method  # blind: no z_t, no rendering
            self._envs[key] = make_env(method, seed, grounder=grounder, **self.env_overrides)
        return self._envs[key], grounder

    # ------------------------------------------------------------------ one episode
    def run(
        self,
        cell: Cell,
        policy_seed: int,
        index: int,
        key: str,
        capture: bool = False,
        record_to: Path | None = None,
    ) -> EpisodeOutput:
        """Run episode ``index`` of ``cell`` with the policy of ``policy_seed``; with ``record_to``, also
        record it as an MCAP file there (camera at :data:`RECORD_FRAME_SIZE` every step, grounding,
        state, commands). Recording only observes: the episode is the same with or without it."""
        env, grounder = self.env(cell, policy_seed)
        policy = self.policy(cell.method, policy_seed)
        description = instruction(cell.task, cell.instruction_type)
        seed = episode_seed(policy_seed, index)
        options = {
            "task": cell.task,
            "layout": cell.layout,
            "distractors": cell.distractors,
            "description": description,
        }
        if grounder is not None:
            grounder.last, grounder.capture, grounder.frames, grounder.step = None, capture, [], 0
        begin = getattr(policy, "begin_episode", None)
        if begin is not None:  # the blind baselines: which tape to play, the random stream
            begin(cell.task, cell.layout, cell.distractors, seed)
        out = EpisodeOutput(record=None)  # type: ignore[arg-type]
        refreshes: list[RefreshRecord] = []
        act = deterministic(policy)

        def timed_act(obs: Any) -> Any:
            started = time.perf_counter()
            action = act(obs)
            out.policy_ms.append((time.perf_counter() - started) * 1000.0)
            return action

        def before_step(step: int, _action: Any) -> None:
            if grounder is not None:
                grounder.last, grounder.step = None, step

        def observe(step: int, info: dict) -> None:
            self._observe(step, info, grounder, env.unwrapped.scene.target_id, refreshes, out)

        with contextlib.ExitStack() as recording:
            recorder = None
            if record_to is not None:
                from services.recording import EnvRecorder

                recorder = recording.enter_context(EnvRecorder(record_to, env))

            def on_reset(obs: Any, info: dict) -> None:
                observe(0, info)
                if recorder is not None:
                    recorder.reset(obs, info)

            def on_step(step: Any) -> None:
                observe(step.index, step.info)
                if recorder is not None:
                    frame, _truth = env.unwrapped.render_camera(*RECORD_FRAME_SIZE)
                    recorder.step(step, frame, grounder.last if grounder is not None else None)

            summary = rollout(
                env,
                timed_act,
                seed=seed,
                options=options,
                on_reset=on_reset,
                before_step=before_step,
                on_step=on_step,
            )
            if recorder is not None:
                recorder.done(summary)
        scene = env.unwrapped.scene
        out.record = self._record(
            cell, policy_seed, index, seed, key, description, scene, env, summary, refreshes
        )
        if grounder is not None:
            out.frames, grounder.frames, grounder.capture = grounder.frames, [], False
        return out

    @staticmethod
    def _observe(
        step: int,
        info: dict,
        grounder: RecordingGrounder | None,
        target_id: str,
        refreshes: list[RefreshRecord],
        out: EpisodeOutput,
    ) -> None:
        if not info.get("refreshed"):
            return
        result = grounder.last if grounder is not None else None
        if result is not None:
            out.timings_ms.append(dict(result.timings_ms))
        record = refresh_record(int(info.get("step", step)), info, result, target_id)
        if record is not None:
            refreshes.append(record)

    def _record(
        self,
        cell: Cell,
        policy_seed: int,
        index: int,
        seed: int,
        key: str,
        description: str,
        scene: Any,
        env: Any,
        summary: EpisodeSummary,
        refreshes: list[RefreshRecord],
    ) -> EpisodeRecord:
        if summary.outcome is None:
            raise ConfigError(f"episode {key}: the environment ended without info['outcome']")
        trajectory = list(env.unwrapped.trajectory)
        stride = max(1, int(getattr(env.unwrapped.config, "refresh_interval", 5)))
        kept = trajectory[::stride] + (
            [trajectory[-1]] if trajectory and (len(trajectory) - 1) % stride else []
        )
        info = summary.info
        placements = info.get("placements") or {}
        return EpisodeRecord(
            key=key,
            experiment_cell=cell.label(),
            method=cell.method,
            variant=cell.variant,
            task=cell.task,
            layout=cell.layout,
            distractors=cell.distractors,
            instruction_type=cell.instruction_type,
            description=description,
            policy_seed=policy_seed,
            episode_index=index,
            episode_seed=seed,
            target_id=scene.target_id,
            outcome=summary.outcome,
            wrong_target_id=summary.wrong_target_id,
            steps=summary.steps,
            completion_time_s=summary.completion_time_s,
            path_length_m=summary.path_length_m,
            shortest_path_m=summary.shortest_path_m,
            distractor_refs=distractor_refs(scene),
            refreshes=refreshes,
            trajectory=[(round(float(e), 2), round(float(n), 2)) for e, n in kept],
            start_pose=tuple(float(v) for v in info.get("start_pose", scene.start_pose)),
            checkpoint=self.checkpoint_label(cell.method, policy_seed),
            protocol=info.get("protocol", scene.protocol),
            placements={k: tuple(float(x) for x in v) for k, v in placements.items()},
            current_mps=_pair(info.get("current_mps")),
            wind_drift_mps=_pair(info.get("wind_drift_mps")),
            collision_id=summary.collision_id,
        )

    def close(self) -> None:
        for env in self._envs.values():
            env.close()
        self._envs.clear()
