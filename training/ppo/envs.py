"""Training and evaluation environments: a ``HarbourEnv`` wired with a method's target-state source."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from control_client.policies import env_config_for
from services.errors import ConfigError

if TYPE_CHECKING:
    from sim_service.env import EnvConfig, HarbourEnv


def make_env(method: str, seed: int, grounder: Any = None, **env_overrides: Any) -> HarbourEnv:
    """A ``HarbourEnv`` wired with ``method``'s target-state source.

    Args:
        method: One of ``METHODS``.
        seed: Seeds the action and observation spaces; episodes are seeded by ``reset(seed=...)``.
        grounder: A ``grounding_service.Grounder`` to share (SGNav only; one is built if None).
        **env_overrides: ``EnvConfig`` fields, see :func:`env_config_for`.
    """
    from sim_service.env import HarbourEnv
    from training.ppo.sources import make_source

    config = env_config_for(method, **env_overrides)
    source = make_source(method, grounder=grounder)
    if source is not None:
        _check_refresh(config, source)
    env = HarbourEnv(config, target_source=source)
    env.action_space.seed(int(seed))
    env.observation_space.seed(int(seed))
    return env


def _check_refresh(config: EnvConfig, source: Any) -> None:
    """The env's refresh interval must match the cache's steps per refresh, or ages would be wrong."""
    cache_config = getattr(source, "config", None) or getattr(
        getattr(source, "grounder", None), "config", None
    )
    steps = getattr(cache_config, "steps_per_refresh", config.refresh_interval)
    if int(steps) != int(config.refresh_interval):
        raise ConfigError(
            f"refresh_interval = {config.refresh_interval} but the grounding cache assumes "
            f"steps_per_refresh = {steps}: set both to the same number of control steps"
        )
