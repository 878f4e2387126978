"""The runtime table (paper Table 3): per-component cost per semantic refresh and per control step.

As in paper section 4.2, frames come from SGNav episodes of Tasks 1 and 3 (``runtime_frames`` refresh
frames each). Every refresh frame contributes the grounder's own stage timings
(``GroundingResult.timings_ms``: prompt construction, detection, filtering, verification, state ...)
and the policy's inference time at that step. Amortised per control step, each refresh window of
``refresh_interval`` steps costs its perception time divided by the window's steps plus the mean
policy time of those steps; statistics are over windows. Timings are wall-clock milliseconds on this
machine and are not resumable (they are re-measured).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from sgnav.evaluation.experiments import Cell
from sgnav.evaluation.results import Row

if TYPE_CHECKING:
    from sgnav.evaluation.config import EvalConfig
    from sgnav.evaluation.episode_loop import EpisodeRunner

#: Tasks whose frames are timed (paper: 1,000 frames each of Tasks 1 and 3).
RUNTIME_TASKS: tuple[int, ...] = (1, 3)
#: Stage names in table order; stages the grounder reports beyond these follow them.
COMPONENT_ORDER: tuple[str, ...] = ("prompts", "detection", "filtering", "verification", "state")
#: The grounder's ``timings_ms`` keys -> the component names of the table.
STAGE_NAMES: dict[str, str] = {"detect": "detection", "filter": "filtering", "verify": "verification"}
#: Keys of ``timings_ms`` that are sums of the others (not components).
TOTAL_KEYS: frozenset[str] = frozenset({"total", "total_ms"})
POLICY = "policy"
TOTAL = "total"
#: Episodes per task at most while collecting frames (guards a grounder that never refreshes).
MAX_EPISODES_PER_TASK = 10_000


def _stats(values: Sequence[float]) -> dict[str, float]:
    array = np.asarray(values, dtype=float)
    return {
        "time_ms": float(array.mean()),
        "std": float(array.std(ddof=1)) if len(array) > 1 else float("nan"),
        "p50_ms": float(np.percentile(array, 50)),
        "p90_ms": float(np.percentile(array, 90)),
        "p95_ms": float(np.percentile(array, 95)),
    }


def collect(config: EvalConfig, runner: EpisodeRunner) -> tuple[list[dict[str, float]], list[list[float]]]:
    """Per refresh frame: component times (ms); per refresh window: the policy times of its steps (ms)."""
    refreshes: list[dict[str, float]] = []
    windows: list[list[float]] = []
    seed = config.seeds[0]
    runner.grounder("full").warmup()  # model loading is not a refresh cost
    for task in RUNTIME_TASKS:
        cell = Cell("runtime", "sgnav", task, "layoutA")
        taken = 0
        for index in range(MAX_EPISODES_PER_TASK):
            if taken >= config.runtime_frames:
                break
            out = runner.run(cell, seed, index, key=f"runtime-t{task}-{index}")
            stride = int(runner.env(cell, seed)[0].unwrapped.config.refresh_interval)
            for k, timings in enumerate(out.timings_ms):
                if taken >= config.runtime_frames:
                    break
                window = out.policy_ms[k * stride : (k + 1) * stride]
                if not window:
                    continue  # the episode ended on this refresh: no control step follows it
                frame = {
                    STAGE_NAMES.get(name, name): float(v)
                    for name, v in timings.items()
                    if name not in TOTAL_KEYS
                }
                frame[POLICY] = window[0]
                refreshes.append(frame)
                windows.append(window)
                taken += 1
    return refreshes, windows


def measure(config: EvalConfig, runner: EpisodeRunner) -> list[Row]:
    """Run the runtime experiment and return its rows (``experiment = runtime``)."""
    refreshes, windows = collect(config, runner)
    if not refreshes:
        return []
    names = [c for c in COMPONENT_ORDER if any(c in f for f in refreshes)]
    names += sorted({k for f in refreshes for k in f} - set(names) - {POLICY})
    per_refresh: dict[str, list[float]] = {n: [f.get(n, 0.0) for f in refreshes] for n in names}
    per_refresh[POLICY] = [f[POLICY] for f in refreshes]
    per_refresh[TOTAL] = [sum(f.values()) for f in refreshes]
    amortised: dict[str, list[float]] = {
        n: [f.get(n, 0.0) / len(w) for f, w in zip(refreshes, windows, strict=True)] for n in names
    }
    amortised[POLICY] = [float(np.mean(w)) for w in windows]
    amortised[TOTAL] = [
        sum(f.get(n, 0.0) for n in names) / len(w) + float(np.mean(w))
        for f, w in zip(refreshes, windows, strict=True)
    ]
    rows: list[Row] = []
    for setting, table in (("per_refresh_ms", per_refresh), ("amortised_ms_per_step", amortised)):
        for component, values in table.items():
            stats = _stats(values)
            std = None if np.isnan(stats["std"]) else stats["std"]
            rows.append(
                Row("runtime", "all", setting, component, "time_ms", stats["time_ms"], std, len(values))
            )
            for metric in ("p50_ms", "p90_ms", "p95_ms"):
                rows.append(
                    Row("runtime", "all", setting, component, metric, stats[metric], None, len(values))
                )
    return rows
