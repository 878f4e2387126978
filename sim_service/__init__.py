"""Harbour simulator: port world as data, ASV dynamics, onboard camera, gymnasium env, Zenoh service.

Importing the package registers the gymnasium id ``SGNav/Harbour-v0`` by string entry point, so
that ``gymnasium.make("SGNav/Harbour-v0")`` works without importing the environment (renderer,
shapely) until an environment is made.
"""

from __future__ import annotations

ENV_ID = "SGNav/Harbour-v0"
#: Registered step limit; equal to ``EnvConfig.max_episode_steps``'s default.
REGISTERED_MAX_EPISODE_STEPS = 600


def register_envs() -> None:
    """Register ``SGNav/Harbour-v0`` with gymnasium (idempotent)."""
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(
            id=ENV_ID,
            entry_point="sim_service.env:HarbourEnv",
            max_episode_steps=REGISTERED_MAX_EPISODE_STEPS,
        )


register_envs()
