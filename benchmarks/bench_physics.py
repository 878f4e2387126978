"""Physics speed: steps per second without rendering (issue goal: >= 3000 steps/s).

Rows: the dynamics alone; ``HarbourEnv.step`` with no target source (dynamics, range beams,
moving traffic, collision/stand-off rules, reward); the same through ``gymnasium.make`` (its
checker, order and time-limit wrappers); and with a truth-only privileged source (ground truth
projected every 5 steps, no pixels). Episodes restart as they end; each row reports the median
of ``--repeats`` runs on one core.

    .venv/bin/python benchmarks/bench_physics.py [--steps 3000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np

from services.target_state import null_target_state


class TruthOnlySource:
    """Privileged source that needs no frame: it only receives the ground truth."""

    privileged = True
    frame_size = None

    def __init__(self) -> None:
        self.seen = 0

    def reset(self, description: str, seed: int) -> None:
        self.seen = 0

    def refresh(self, frame, truth):  # noqa: ANN001, ANN201 - protocol signature
        self.seen += truth is not None
        return null_target_state()

    def tick(self):  # noqa: ANN201
        return null_target_state()


def _actions(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.stack([rng.uniform(-0.5, 0.5, n), rng.uniform(0.2, 1.0, n)], 1).astype(np.float32)


def time_dynamics(steps: int) -> float:
    from sim_service.dynamics import ASVDynamics

    dyn = ASVDynamics()
    dyn.reset((0.0, 0.0, 0.0))
    actions = _actions(steps)
    start = time.perf_counter()
    for action in actions:
        dyn.step(action)
    return time.perf_counter() - start


def time_env(steps: int, make: Callable[[], object]) -> float:
    env = make()
    env.reset(seed=0)
    actions = _actions(steps)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return time.perf_counter() - start


def main() -> None:
    import gymnasium
    from rich.console import Console
    from rich.table import Table

    import sim_service
    from sim_service.env import EnvConfig, HarbourEnv

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    config = EnvConfig(compute_shortest_path=False)
    rows: list[tuple[str, Callable[[int], float]]] = [
        ("ASVDynamics.step (physics only)", time_dynamics),
        ("HarbourEnv.step, no source", lambda n: time_env(n, lambda: HarbourEnv(config))),
        (
            "gymnasium.make env.step, no source",
            lambda n: time_env(n, lambda: gymnasium.make(sim_service.ENV_ID, config=config)),
        ),
        (
            "HarbourEnv.step, truth-only source (K=5)",
            lambda n: time_env(n, lambda: HarbourEnv(config, target_source=TruthOnlySource())),
        ),
    ]
    table = Table(title=f"Physics without rendering ({args.steps} steps x {args.repeats}, median)")
    for column in ("path", "steps/s", "us/step", "goal >= 3000/s"):
        table.add_column(column, justify="right" if column != "path" else "left")
    console = Console()
    with console.status("timing...") as status:
        for name, timer in rows:
            status.update(f"timing {name}")
            timer(200)  # warm-up: imports, caches
            seconds = statistics.median(timer(args.steps) for _ in range(args.repeats))
            rate = args.steps / seconds
            table.add_row(name, f"{rate:,.0f}", f"{1e6 / rate:.1f}", "yes" if rate >= 3000 else "NO")
    console.print(table)


if __name__ == "__main__":
    main()
