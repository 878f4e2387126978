"""Harbour simulator: port world as data, ASV dynamics, onboard camera, gymnasium env, Zenoh service.

Importing the package registers the gymnasium id ``SGNav/Harbour-v0`` (string entry point
``sim_service.env:HarbourEnv``), so ``gymnasium.make("SGNav/Harbour-v0")`` works after
``import sim_service``. The import stays light: if gymnasium is not loaded yet, registration waits
until it is (an import hook), so the ``sgnav`` CLI never pays for gymnasium and numpy.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
from types import ModuleType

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


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """Finds ``gymnasium.envs`` the normal way and registers our id right after it has run."""

    def find_spec(self, fullname: str, path: object = None, target: ModuleType | None = None) -> object:
        if fullname != "gymnasium.envs":
            return None
        sys.meta_path.remove(self)  # one shot
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)  # type: ignore[arg-type]
        if spec is None or spec.loader is None:
            return spec
        run_module = spec.loader.exec_module

        def exec_module(module: ModuleType) -> None:
            run_module(module)
            register_envs()

        spec.loader.exec_module = exec_module  # type: ignore[method-assign]
        return spec


if "gymnasium.envs" in sys.modules:
    register_envs()
elif not any(isinstance(f, _RegisterWhenGymnasiumLoads) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
