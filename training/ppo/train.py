"""PPO training of the four methods (paper section 4.2, Experiment 1): one run per method and seed.

A :class:`TrainConfig` maps onto stable-baselines3's ``PPO`` keyword arguments; everything else
(outcome logging, the episode budget, progress, periodic checkpoints) is a callback. A run writes::

    {out}/{method}_seed{seed}.zip           final policy (optimizer state stripped: inference only)
    {out}/{method}_seed{seed}.json          run record: budget used, wall time, quick evaluation
    {runs_dir}/{method}_seed{seed}/         TensorBoard logs and full periodic checkpoints (resume)

``--resume`` goes on exactly from a periodic checkpoint; ``continue_from`` takes a finished run's
shipped zip to a larger budget (a second stage, with a new optimizer), which the run record lists.
"""

from __future__ import annotations

import datetime as dt
import functools
import logging
import subprocess
from pathlib import Path
from typing import Any

from services.errors import ConfigError
from sim_service import seeds
from training.ppo.callbacks import write_json_atomic
from training.ppo.config import (  # noqa: F401 - re-exported: the training API lives here too
    METHOD_PRESETS,
    PRESETS,
    PPOSettings,
    TrainConfig,
    build_config,
)

log = logging.getLogger("sgnav.train")
#: Total timesteps the run is given when its budget is counted in episodes (the callback stops it).
_EPISODE_BUDGET_CEILING = 10**9


def ppo_kwargs(config: TrainConfig) -> dict[str, Any]:
    """``PPO(...)`` keyword arguments of ``config`` (policy_kwargs from the method's network shape)."""
    from control_client.policies import policy_kwargs_for

    batch = min(config.ppo.batch_size, config.ppo.n_steps * config.n_envs)
    return {
        **config.ppo.ppo_arguments(),
        "batch_size": batch,
        "policy_kwargs": policy_kwargs_for(config.method),
        "seed": config.seed,
        "device": "cpu",
        "verbose": 0,
    }


#: Env settings of training envs (a run's ``env`` settings override them): nothing reads the refresh
#: truth in ``info`` or the episode's shortest path while training.
TRAINING_ENV_DEFAULTS: dict[str, Any] = {"truth_in_info": False, "compute_shortest_path": False}


def _make_one(method: str, rank_seed: int, env: dict[str, Any], grounder: Any = None) -> Any:
    """One monitored, journalled env (module level, so SubprocVecEnv can pickle it)."""
    from stable_baselines3.common.monitor import Monitor

    from training.ppo.envs import make_env
    from training.ppo.resume import EpisodeJournal

    env = make_env(method, rank_seed, grounder=grounder, **{**TRAINING_ENV_DEFAULTS, **env})
    return EpisodeJournal(Monitor(env))


def make_vec_env(config: TrainConfig, grounder: Any = None) -> Any:
    """The seeded vectorised training env. With ``dummy`` all envs share one grounder (models load
    once); ``subproc`` workers build their own."""
    import torch
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from training.ppo.vec_env import FreshInfoVecEnv

    torch.set_num_threads(1)
    if config.vec_env == "subproc":
        factories = [
            functools.partial(_make_one, config.method, config.seed + i, config.env)
            for i in range(config.n_envs)
        ]
        vec = SubprocVecEnv(factories, start_method="spawn")
    else:
        if grounder is None and config.method == "sgnav":
            from grounding_service.pipeline import Grounder

            grounder = Grounder()
        factories = [
            functools.partial(_make_one, config.method, config.seed + i, config.env, grounder)
            for i in range(config.n_envs)
        ]
        vec = FreshInfoVecEnv(factories)
    return vec


def git_commit(repo: Path | None = None) -> str:
    """The commit the code is at (``unknown`` outside a git checkout)."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=repo or Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            check=True,
            timeout=10,
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _load_to_train_on(path: Path, config: TrainConfig) -> Any:
    """A zip loaded to go on training: the run's learning rate and clip range, not the saved ones."""
    from control_client.policies import safe_load

    return safe_load(
        path, config.method, learning_rate=config.ppo.learning_rate, clip_range=config.ppo.clip_range
    )


def _fresh_episodes_after(done_episodes: int, config: TrainConfig, vec: Any, outcomes: Any) -> None:
    """Go on without the environments' exact state: count from ``done_episodes`` and seed the episodes
    after them (a checkpoint without resume state, or a continued run's first stage)."""
    outcomes.episodes = done_episodes
    vec.seed(seeds.training_run_start(config.seed) + done_episodes)


def _first_stage_record(config: TrainConfig) -> dict[str, Any]:
    """The run record in ``config.continue_from``, checked against ``config``.

    The shipped zips hold no optimizer state (``strip_optimizer``), so Adam starts afresh; a run
    directory's periodic checkpoint (``--resume``) is the exact way on and takes precedence.

    Raises:
        ConfigError: The files are missing, the run was trained with other settings, or it has
            already spent this run's budget.
    """
    import json

    directory = Path(config.continue_from)
    zip_path = directory / f"{config.run_name}.zip"
    record_path = zip_path.with_suffix(".json")
    if not zip_path.is_file() or not record_path.is_file():
        raise ConfigError(
            f"--continue-from {directory}: {zip_path.name} and its run record {record_path.name} must "
            "both be there"
        )
    previous = json.loads(record_path.read_text(encoding="utf-8"))
    expected = {
        "method": config.method,
        "seed": config.seed,
        "protocol": config.protocol,
        "n_envs": config.n_envs,
        "env": config.env,
        "ppo": config.ppo.model_dump(),
    }
    if isinstance(previous.get("ppo"), dict):  # records from before a setting existed hold its default
        previous = {**previous, "ppo": PPOSettings.model_validate(previous["ppo"]).model_dump()}
    for key, value in expected.items():
        if previous.get(key) != value:
            raise ConfigError(
                f"--continue-from {record_path}: its {key} is {previous.get(key)!r}, this run's is "
                f"{value!r}; a continued run keeps the first stage's settings"
            )
    spent, budget, unit = (
        (int(previous["timesteps"]), config.timesteps, "steps")
        if config.timesteps is not None
        else (int(previous["episodes"]), config.episodes, "episodes")
    )
    if budget is None or spent >= budget:
        raise ConfigError(
            f"--continue-from {record_path}: that run has already trained {spent} {unit}, this run's "
            f"budget is {budget}: give a larger --{unit}"
        )
    return previous


#: What a run record's ``stages`` keep of each stage's record.
_STAGE_FIELDS = ("episodes", "timesteps", "wall_s", "commit", "date", "budget")


def _add_stage(record: dict[str, Any], previous: dict[str, Any], source: Path) -> None:
    """A continued run's record: every stage, outcome totals and wall time over all of them."""
    first = {k: previous.get(k) for k in _STAGE_FIELDS}
    stages = list(previous.get("stages") or [{**first, "optimizer": "new"}])
    stages.append(
        {
            **{k: record[k] for k in _STAGE_FIELDS},
            "optimizer": "new (the first stage's zip holds no optimizer state)",
            "continued_from": str(source),
        }
    )
    record["stages"] = stages
    totals = dict(previous.get("train_outcomes") or {})
    for outcome, count in record["train_outcomes"].items():
        totals[outcome] = totals.get(outcome, 0) + count
    record["train_outcomes"] = totals
    record["wall_s"] = round(sum(float(stage.get("wall_s") or 0.0) for stage in stages), 1)


def run_training(config: TrainConfig, resume: bool = False, grounder: Any = None) -> dict[str, Any]:
    """Train one policy and write its final zip and run record; returns the record.

    Args:
        config: The run.
        resume: Continue from the newest periodic checkpoint of this run, if any (before
            ``config.continue_from``, which an interrupted continuation's checkpoints then supersede).
        grounder: A grounder to share (SGNav with ``dummy`` envs); one is built if None.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.utils import set_random_seed

    from control_client.policies import strip_optimizer
    from training.ppo import resume as resume_state
    from training.ppo.callbacks import (
        EpisodeOutcomeCallback,
        LearningRateCallback,
        PeriodicCheckpointCallback,
        RichProgressCallback,
        latest_checkpoint,
    )

    torch.set_num_threads(1)
    commit = git_commit()  # the code that trains, read before a long run lets the checkout move on
    set_random_seed(config.seed)
    run_dir = config.runs_dir / config.run_name
    ckpt_dir = run_dir / "checkpoints"
    if grounder is None and config.method == "sgnav" and config.vec_env == "dummy":
        from grounding_service.pipeline import Grounder

        grounder = Grounder()
    vec = make_vec_env(config, grounder)
    found = latest_checkpoint(ckpt_dir) if resume else None
    done_steps, done_episodes = 0, 0
    previous: dict[str, Any] | None = None
    outcomes = EpisodeOutcomeCallback(config.episodes if config.timesteps is None else None)
    wall_before = 0.0
    if found is not None:
        path, state = found
        done_steps, done_episodes = int(state["timesteps"]), int(state["episodes"])
        wall_before = float(state.get("wall_s") or 0.0)
        if config.continue_from is not None:  # an interrupted continuation: its first stage still counts
            previous = _first_stage_record(config)
        model = _load_to_train_on(path, config)
        if model.n_envs != vec.num_envs:
            raise ConfigError(
                f"{path} was trained with {model.n_envs} environments, this run has {vec.num_envs}: "
                "resume with the same --n-envs"
            )
        model.set_env(vec)
        saved = state.get("resume")
        if saved is not None and saved.get("format") == resume_state.RESUME_FORMAT:
            # The interrupted run's environments, RNGs and counters: it goes on exactly.
            resume_state.restore(model, vec, outcomes, saved)
        else:  # a checkpoint without that state: fresh episodes from where it stopped
            log.warning("%s: no exact resume state; continuing with fresh episodes", path)
            _fresh_episodes_after(done_episodes, config, vec, outcomes)
    elif config.continue_from is not None:
        previous = _first_stage_record(config)
        done_steps, done_episodes = int(previous["timesteps"]), int(previous["episodes"])
        model = _load_to_train_on(Path(config.continue_from) / f"{config.run_name}.zip", config)
        model.set_env(vec)
        model.num_timesteps = done_steps
        _fresh_episodes_after(done_episodes, config, vec, outcomes)
    else:
        tb = str(run_dir / "tensorboard") if config.tensorboard else None
        from control_client.methods import spec_for

        model = PPO(spec_for(config.method).policy, vec, tensorboard_log=tb, **ppo_kwargs(config))
        # PPO seeds env i with seed + i, which would replay seed s+1's episodes in seed s's env 1: spread
        # the runs apart inside the training seed range (later resets draw from that range too).
        vec.seed(seeds.training_run_start(config.seed))
    checkpoints = PeriodicCheckpointCallback(
        ckpt_dir, config.checkpoint_every, outcomes, config.keep_checkpoints, wall_before
    )
    callbacks = [outcomes, checkpoints]
    if config.timesteps is not None:
        total, unit = config.timesteps, "steps"
    else:
        total, unit = int(config.episodes or 0), "episodes"
    if config.ppo.learning_rate_schedule != "constant":
        callbacks.append(LearningRateCallback(config.ppo, outcomes, total, unit))
    if config.progress_bar:
        callbacks.append(RichProgressCallback(outcomes, total, unit, config.run_name))
    remaining = (
        max(0, config.timesteps - done_steps) if config.timesteps is not None else _EPISODE_BUDGET_CEILING
    )
    if remaining > 0 and (config.timesteps is not None or done_episodes < total):
        model.learn(
            remaining,
            callback=CallbackList(callbacks),
            tb_log_name="ppo",
            reset_num_timesteps=found is None and previous is None,
        )
        checkpoints.save()
    # else: the budget was already spent (a finished run resumed): its newest checkpoint stands
    wall_s = checkpoints.wall_s
    vec.close()
    config.out.mkdir(parents=True, exist_ok=True)
    final = config.out / f"{config.run_name}.zip"
    tmp = config.out / f"{config.run_name}.tmp.zip"
    model.save(tmp)
    strip_optimizer(tmp)
    tmp.replace(final)
    record: dict[str, Any] = {
        "method": config.method,
        "seed": config.seed,
        "preset": config.preset,
        "protocol": config.protocol,
        # What the run was given (the figures below are what it used: a run ends after its rollout).
        "budget": {"episodes": config.episodes, "timesteps": config.timesteps},
        "timesteps": int(model.num_timesteps),
        "episodes": int(outcomes.episodes),
        "train_outcomes": dict(outcomes.totals),
        "train_success_rate_last100": round(outcomes.success_rate(), 4),
        "wall_s": round(wall_s, 1),
        "commit": commit,
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "n_envs": config.n_envs,
        "ppo": config.ppo.model_dump(),
        "env": config.env,
    }
    if previous is not None:
        _add_stage(record, previous, config.continue_from)
    if config.eval_episodes_per_task > 0:
        from training.ppo.quick_eval import quick_evaluate

        record["eval"] = quick_evaluate(
            model, config.method, config.eval_episodes_per_task, grounder=grounder, protocol=config.protocol
        )
    write_json_atomic(config.out / f"{config.run_name}.json", record)
    return record
