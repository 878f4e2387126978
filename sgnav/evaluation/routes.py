"""Exp-1 and Exp-4 outcomes split by whether the straight route to the target is blocked.

A ``randomised`` scene may place another candidate so that the straight line from the start to the
instructed target crosses its stand-off region (:func:`sim_service.paths.direct_route_blockers`):
entering it ends the episode as wrong target, so the scene asks for a detour the policy must infer
from sensing that shows the object but not that it is a candidate. The split is decided by the
rebuilt scene alone (ground truth), never by what the method did; it explains which part of a
missed SR lies in those scenes. ``paper`` scenes never block the route.

Rows: experiment ``routes``, task, setting ``layout<X>|blocked`` or ``layout<X>|clear`` (or
``layout<X>`` for the share of blocked episodes), the method id, and the outcome shares per seed
aggregated as every other table's (mean and sample std over seeds, ``n`` pooled).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from services.errors import ConfigError
from sgnav.evaluation import metrics as M
from sgnav.evaluation.experiments import breakdown_cells
from sgnav.evaluation.results import Row

if TYPE_CHECKING:
    from sgnav.evaluation.episodes import EpisodeRecord
    from sgnav.evaluation.experiments import Cell
    from sim_service.world import Scene

ROUTES_ID = "routes"
SPLITS = ("blocked", "clear")
#: The share (%) of a cell's episodes whose straight route is blocked.
BLOCKED_SHARE = "blocked_share"
#: Outcome shares reported for each split.
ROUTE_METRICS: dict[str, Callable[[Sequence[EpisodeRecord]], M.MetricValue]] = {
    "SR": M.success_rate,
    "WTR_reached": M.wrong_target_reached_rate,
    "ColR": M.collision_rate,
    "timeout": M.timeout_rate,
}
#: Records round start and placements to 3 decimals (metres, radians); rebuilt ones must agree to that.
PLACEMENT_TOLERANCE = 1e-3

SceneKey = tuple[int, str, str, int, str]


class RouteSplit:
    """Whether an episode's straight route is blocked, from its scene rebuilt by the simulator
    (cached per scene: every method of a cell and seed runs the same scenes)."""

    def __init__(self) -> None:
        self._blocked: dict[SceneKey, bool] = {}

    def blocked(self, record: EpisodeRecord) -> bool:
        """Raises:
        ConfigError: the rebuilt scene is not the one the record ran (another simulator version).
        """
        key = (record.task, record.layout, record.distractors, record.episode_seed, record.protocol)
        if key not in self._blocked:
            from sim_service.paths import direct_route_blockers
            from sim_service.world import build_scene

            scene = build_scene(*key[:4], protocol=record.protocol)
            _check_same_scene(record, scene)
            self._blocked[key] = bool(direct_route_blockers(scene))
        return self._blocked[key]


def _check_same_scene(record: EpisodeRecord, scene: Scene) -> None:
    def close(a: Sequence[float], b: Sequence[float]) -> bool:
        if len(a) != len(b):
            return False
        return all(math.isclose(x, y, abs_tol=PLACEMENT_TOLERANCE) for x, y in zip(a, b, strict=True))

    start = tuple(float(v) for v in scene.start_pose)
    if record.start_pose and not close(record.start_pose, start):
        raise ConfigError(
            f"episode {record.key}: its start {record.start_pose} is not the rebuilt scene's {start}; "
            "the records come from another simulator version"
        )
    rebuilt = scene.placements()
    for object_id, placement in record.placements.items():
        if object_id not in rebuilt or not close(placement, rebuilt[object_id]):
            raise ConfigError(
                f"episode {record.key}: {object_id} was placed at {list(placement)}, the rebuilt scene has "
                f"{rebuilt.get(object_id)}; the records come from another simulator version"
            )


def route_rows(episodes: Callable[[Cell, int], Sequence[EpisodeRecord]], seeds: Sequence[int]) -> list[Row]:
    """The blocked share and each split's outcome shares for every Exp-1 and held-out Exp-4 cell."""
    split = RouteSplit()
    rows: list[Row] = []
    for cell in breakdown_cells():
        setting = f"layout{cell.layout}"
        by_seed = [list(episodes(cell, seed)) for seed in seeds]
        flags = [[split.blocked(e) for e in seed_episodes] for seed_episodes in by_seed]
        share = M.aggregate([M.rate(sum(f), len(f)) for f in flags])
        if share.mean is not None:
            rows.append(
                Row(
                    ROUTES_ID,
                    str(cell.task),
                    setting,
                    cell.method_id,
                    BLOCKED_SHARE,
                    share.mean,
                    share.std,
                    share.n,
                )
            )
        for name in SPLITS:
            want = name == "blocked"
            parts = [
                [e for e, f in zip(seed_episodes, seed_flags, strict=True) if f == want]
                for seed_episodes, seed_flags in zip(by_seed, flags, strict=True)
            ]
            for metric, of in ROUTE_METRICS.items():
                agg = M.aggregate([of(part) for part in parts])
                if agg.mean is not None:
                    rows.append(
                        Row(
                            ROUTES_ID,
                            str(cell.task),
                            f"{setting}|{name}",
                            cell.method_id,
                            metric,
                            agg.mean,
                            agg.std,
                            agg.n,
                        )
                    )
    return rows
