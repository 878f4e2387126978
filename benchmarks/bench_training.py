"""Training throughput per method: PPO steps per second of CPU time, PPO updates included.

Each method trains a fresh PPO model with the project's training settings (``training.ppo``: the
``paper`` preset's PPO hyper-parameters, its vectorised env, one torch thread) for ``--rollouts``
rollouts of ``n_envs x n_steps`` steps on the chosen protocol. Rows give the whole rate (collection
and updates), and the two phases apart: collecting (env steps, rendering, grounding, policy
forward passes) and updating (PPO epochs over the rollout). Times are the process's CPU time
(one process: dummy vectorised envs, torch and OpenCV pinned to one thread), so a shared machine's
load does not change them; the wall time is printed beside it. Goals (the policies issue): SGNav
>= 1,000 steps/s, Oracle and No-Target >= 3,000, Vision-Only >= 800.

    .venv/bin/python benchmarks/bench_training.py [--rollouts 2] [--methods sgnav,oracle] [--protocol paper]
        [--n-envs 16 --n-steps 128 --n-epochs 4]     # candidate settings instead of the preset's
"""

from __future__ import annotations

import os
import time
from typing import Annotated

import typer

#: Each method's goal (steps/s, PPO updates included).
GOALS = {"sgnav": 1000, "oracle": 3000, "no_target": 3000, "vision_only": 800}


def measure(
    method: str, rollouts: int, protocol: str, seed: int, overrides: dict | None = None
) -> dict[str, float]:
    """Train ``method`` for ``rollouts`` rollouts; CPU and wall seconds of collection and updates.

    ``overrides``: ``TrainConfig`` fields replacing the preset's (``n_envs``, ``ppo``), to time
    candidate settings."""
    import cv2
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from control_client.methods import spec_for
    from training.ppo.config import build_config
    from training.ppo.train import make_vec_env, ppo_kwargs

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    config = build_config(
        "paper", method=method, seed=seed, protocol=protocol, tensorboard=False, **(overrides or {})
    )
    vec = make_vec_env(config)
    model = PPO(spec_for(method).policy, vec, **ppo_kwargs(config))
    phases = {"collect_cpu": 0.0, "update_cpu": 0.0, "collect_wall": 0.0, "update_wall": 0.0}

    class PhaseTimer(BaseCallback):
        """Splits time at rollout boundaries: SB3 updates between ``on_rollout_end`` and the next start."""

        def _mark(self) -> None:
            self.mark = (time.process_time(), time.perf_counter())

        def _lap(self, phase: str) -> None:
            cpu, wall = time.process_time(), time.perf_counter()
            phases[f"{phase}_cpu"] += cpu - self.mark[0]
            phases[f"{phase}_wall"] += wall - self.mark[1]
            self.mark = (cpu, wall)

        def _on_training_start(self) -> None:
            self._mark()  # learn()'s set-up (env resets) is neither phase

        def _on_rollout_start(self) -> None:
            self._lap("update")

        def _on_rollout_end(self) -> None:
            self._lap("collect")

        def _on_training_end(self) -> None:
            self._lap("update")

        def _on_step(self) -> bool:
            return True

    steps = rollouts * config.n_envs * config.ppo.n_steps
    timer = PhaseTimer()
    model.learn(total_timesteps=steps, callback=timer)
    vec.close()
    return {"steps": float(model.num_timesteps), **phases}


def main(
    rollouts: Annotated[
        int, typer.Option(min=1, help="Rollouts per method (n_envs x n_steps steps each).")
    ] = 2,
    methods: Annotated[
        str, typer.Option(help="Comma list of methods.")
    ] = "sgnav,oracle,no_target,vision_only",
    protocol: Annotated[str, typer.Option(help="Scene protocol: paper or randomised.")] = "randomised",
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    n_envs: Annotated[
        int | None, typer.Option(min=1, help="Vectorised envs (default: the preset's).")
    ] = None,
    n_steps: Annotated[
        int | None, typer.Option(min=8, help="Rollout steps per env (default: preset's).")
    ] = None,
    n_epochs: Annotated[
        int | None, typer.Option(min=1, help="PPO epochs a rollout (default: preset's).")
    ] = None,
) -> None:
    """Time PPO training of each method and print steps/s against the goals."""
    from rich.console import Console
    from rich.table import Table

    from control_client.methods import check_method

    names = [m.strip() for m in methods.split(",") if m.strip()]
    ppo = {k: v for k, v in (("n_steps", n_steps), ("n_epochs", n_epochs)) if v is not None}
    overrides: dict = {"n_envs": n_envs} if n_envs is not None else {}
    if ppo:
        overrides["ppo"] = ppo
    for name in names:
        check_method(name)
    console = Console()
    settings = ", ".join(
        f"{k} {v}" for k, v in {**overrides, **overrides.get("ppo", {})}.items() if k != "ppo"
    )
    table = Table(
        title=f"PPO training throughput ({protocol} protocol, {rollouts} rollouts a method, CPU time, "
        f"load {os.getloadavg()[0]:.1f} at start{'; ' + settings if settings else ''})"
    )
    for column in ("method", "steps", "steps/s", "collect steps/s", "update share", "wall steps/s", "goal"):
        table.add_column(column, justify="left" if column == "method" else "right")
    for name in names:
        with console.status(f"training {name}"):
            result = measure(name, rollouts, protocol, seed, overrides)
        cpu = result["collect_cpu"] + result["update_cpu"]
        wall = result["collect_wall"] + result["update_wall"]
        rate = result["steps"] / cpu
        table.add_row(
            name,
            f"{result['steps']:.0f}",
            f"{rate:,.0f}",
            f"{result['steps'] / result['collect_cpu']:,.0f}",
            f"{result['update_cpu'] / cpu:.0%}",
            f"{result['steps'] / wall:,.0f}",
            f"{GOALS[name]:,} {'met' if rate >= GOALS[name] else 'NOT met'}",
        )
    table.caption = f"load average {os.getloadavg()[0]:.1f} at the end"
    console.print(table)


if __name__ == "__main__":
    typer.run(main)
