"""Training settings: PPO hyper-parameters, one run's configuration, the named budgets, and the
rules every method is held to (equal budgets, checkpoint selection, seeds apart from evaluation's).

Light on purpose (pydantic only): ``sgnav train`` reads its option defaults from :class:`TrainConfig`
without importing stable-baselines3.

Equal budgets: every preset gives every method the same number of training episodes and the same
PPO hyper-parameters (``METHOD_PRESETS`` is empty); only ``--timesteps`` / ``--episodes`` or a
config file change a run's budget. Selection (:data:`SELECTION_RULE`): the checkpoint at the end of
the budget is the one shipped, for every method; none is picked by its evaluation. Seeds
(``sim_service.seeds``): training episodes come from the training range (100,000,000+), the quick
evaluation from the validation range (``sim_service.seeds.VALIDATION``, 5,000,000+), both apart from the
evaluation's (1,000,000 + 10,000 x policy seed + index).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from control_client.methods import MethodName, check_method
from services.config import validate
from services.errors import ConfigError

#: Scene protocols (``sim_service.world_data.PROTOCOLS``; not imported: this module stays light).
PROTOCOLS: tuple[str, ...] = ("paper", "randomised")


class PPOSettings(BaseModel):
    """The PPO hyper-parameters (stable-baselines3 names). Defaults: the authors' release's 4 epochs and
    128-step rollouts (16 envs, so a rollout is still 2,048 steps), with a higher learning rate (3e-4
    instead of 1e-4). Against 10 epochs over 4 x 512-step rollouts, the Oracle learned as well in
    1,000 episodes (three seeds each) at 1.4-1.7x the training steps per second (README)."""

    model_config = ConfigDict(extra="forbid")

    learning_rate: float = Field(3e-4, gt=0, le=1)
    learning_rate_schedule: Literal["constant", "linear"] = Field(
        "constant",
        description="linear: the rate falls in a straight line from learning_rate to "
        "learning_rate x learning_rate_end over the run's budget (episodes or steps, continued stages "
        "counted from the first)",
    )
    learning_rate_end: float = Field(0.0, ge=0, le=1, description="Linear schedule's end, a fraction")
    n_steps: int = Field(128, ge=8, description="Rollout length per environment")
    batch_size: int = Field(256, ge=2)
    n_epochs: int = Field(4, ge=1)
    gamma: float = Field(0.99, gt=0, le=1)
    gae_lambda: float = Field(0.95, ge=0, le=1)
    clip_range: float = Field(0.2, gt=0, le=1)
    ent_coef: float = Field(0.001, ge=0)
    vf_coef: float = Field(0.5, ge=0)
    max_grad_norm: float = Field(0.5, gt=0)

    def ppo_arguments(self) -> dict[str, Any]:
        """The stable-baselines3 ``PPO(...)`` arguments (the schedule is applied by a callback)."""
        return self.model_dump(exclude={"learning_rate_schedule", "learning_rate_end"})

    def rate_at(self, progress: float) -> float:
        """The learning rate when ``progress`` (0 to 1) of the budget is spent."""
        if self.learning_rate_schedule == "constant":
            return self.learning_rate
        done = min(max(progress, 0.0), 1.0)
        return self.learning_rate * (1.0 - done * (1.0 - self.learning_rate_end))


class TrainConfig(BaseModel):
    """One training run. Exactly one budget applies: ``timesteps`` if set, else ``episodes``."""

    model_config = ConfigDict(extra="forbid")

    method: MethodName = "sgnav"
    seed: int = Field(0, ge=0, le=999)
    preset: str = "paper"
    timesteps: int | None = Field(None, ge=1)
    episodes: int | None = Field(9000, ge=1, description="Paper protocol: 9,000 episodes a method")
    n_envs: int = Field(16, ge=1, le=64, description="Vectorised envs (16 x 128 steps a rollout)")
    vec_env: Literal["dummy", "subproc"] = "dummy"
    out: Path = Path("runs/train")
    runs_dir: Path = Field(Path("runs/train"), description="TensorBoard logs and periodic checkpoints")
    checkpoint_every: int = Field(20_000, ge=1, description="Timesteps between periodic checkpoints")
    keep_checkpoints: int = Field(
        3, ge=1, description="Newest periodic checkpoints kept (older ones are deleted after each save)"
    )
    eval_episodes_per_task: int = Field(20, ge=0, description="Quick deterministic evaluation after training")
    continue_from: Path | None = Field(
        None,
        description="A finished set's directory: the run starts from its {method}_seed{seed}.zip and run "
        "record there (same settings, a smaller budget spent) and trains on up to this run's budget",
    )
    progress_bar: bool = True
    tensorboard: bool = True
    ppo: PPOSettings = Field(default_factory=PPOSettings)
    #: ``EnvConfig`` fields of the training environments (``protocol``: the scene protocol,
    #: ``paper`` or ``randomised``; ``sgnav train --protocol`` sets it).
    env: dict[str, Any] = Field(
        default_factory=lambda: {"layout": "A", "tasks": [1, 2, 3], "protocol": "paper"}
    )

    @property
    def protocol(self) -> str:
        """The scene protocol the run trains (and quick-evaluates) on."""
        return str(self.env.get("protocol", "paper"))

    @model_validator(mode="after")
    def _budget(self) -> TrainConfig:
        if self.timesteps is None and self.episodes is None:
            raise ValueError("set a budget: timesteps or episodes")
        return self

    @property
    def run_name(self) -> str:
        return f"{self.method}_seed{self.seed}"


#: Episodes a method of the ``quick`` preset trains (every method the same: about 1/9 of the paper's).
QUICK_EPISODES = 1000
#: How a shipped checkpoint is chosen, for every method alike: the last one of the equal budget.
SELECTION_RULE = "final checkpoint of the run (no selection)"

#: Named budgets, each the same for every method. ``paper`` is the protocol of the paper (9,000
#: episodes a method); ``quick`` is this project's reduced budget (9,000 episodes x 4 methods x 3 seeds
#: is ~25 M steps, days on 2 cores): 1,000 episodes a method; ``ci`` proves the pipeline end to end in
#: seconds. The checkpoints shipped before the equal-episode ``quick`` were trained with per-method
#: step budgets (their manifest says which); a later issue retrains them.
PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"episodes": 9000, "timesteps": None},
    "quick": {"episodes": QUICK_EPISODES, "timesteps": None, "checkpoint_every": 25_000},
    "ci": {
        "timesteps": 1024,
        "episodes": None,
        "n_envs": 2,
        "checkpoint_every": 512,
        "eval_episodes_per_task": 1,
        "ppo": {"n_steps": 256, "batch_size": 128, "n_epochs": 2},
    },
}


#: Per-method changes to a preset: none. Budgets and hyper-parameters are the same for every method
#: (issue 11: unequal budgets made the comparison unfair); the mapping stays for experiments.
METHOD_PRESETS: dict[str, dict[str, dict[str, Any]]] = {}


def build_config(preset: str = "paper", base: dict[str, Any] | None = None, **overrides: Any) -> TrainConfig:
    """A validated :class:`TrainConfig`: preset, then a config file's data, then CLI overrides.

    ``protocol`` (an override, as ``sgnav train --protocol``) goes into the env settings.

    Raises:
        ConfigError: Unknown preset or protocol, or an invalid field (the message names it).
    """
    if preset not in PRESETS:
        raise ConfigError(f"preset {preset!r} is unknown: use one of {', '.join(PRESETS)}")
    cli = {k: v for k, v in overrides.items() if v is not None}
    protocol = cli.pop("protocol", None)
    method = str(
        cli.get("method") or (base or {}).get("method") or TrainConfig.model_fields["method"].default
    )
    check_method(method)
    data: dict[str, Any] = {"preset": preset, **_deep_copy(PRESETS[preset])}
    for layer in (METHOD_PRESETS.get(preset, {}).get(method, {}), base or {}, cli):
        for key, value in layer.items():
            if key == "ppo" and isinstance(value, dict):
                data["ppo"] = {**data.get("ppo", {}), **value}
            else:
                data[key] = value
        # A layer that sets one budget replaces the other.
        if layer.get("timesteps") is not None:
            data["episodes"] = None
        elif layer.get("episodes") is not None:
            data["timesteps"] = None
    if protocol is not None:
        default_env = TrainConfig.model_fields["env"].default_factory()  # type: ignore[misc]
        data["env"] = {**dict(data.get("env") or default_env), "protocol": protocol}
    env_protocol = (data.get("env") or {}).get("protocol", "paper")
    if env_protocol not in PROTOCOLS:
        raise ConfigError(f"protocol {env_protocol!r} is unknown: use one of {', '.join(PROTOCOLS)}")
    return validate(TrainConfig, data, f"training config (preset {preset!r})")


def _deep_copy(data: dict[str, Any]) -> dict[str, Any]:
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
