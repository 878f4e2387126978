"""Shortest feasible path from the start to the instructed target's stand-off region.

The path-efficiency metric divides this length by the path the ASV actually sailed. "Feasible"
means the hull centre keeps ``clearance_m`` from every footprint and structure, stays that far
inside the water bounds and never enters another candidate's stand-off region (that would end the
episode as wrong target). Moving traffic is left out: it does not block a route for good.

Method: a visibility graph over the vertices of the inflated obstacles (shapely buffers with few
segments per quarter circle) and sample points on the goal region's boundary, searched lazily
with A* (straight-line distance to the goal region as the heuristic); a node's edges are tested
all at once with vectorised ``shapely.covers``. Results are cached per scene and start.
"""

from __future__ import annotations

import heapq
import math
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import Point, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

if TYPE_CHECKING:
    from sim_service.world import Scene

#: Segments per quarter circle of the inflated outlines: few nodes, < 8 % radius error.
QUAD_SEGMENTS = 2
#: Graph nodes sit this far (m) outside the inflated outlines so that edges between them are free.
NODE_OFFSET_M = 0.05
#: Spacing (m) of the goal-boundary sample points, and their most.
GOAL_SAMPLE_SPACING_M = 1.0
GOAL_SAMPLES_MAX = 96
_CACHE_SIZE = 16
_cache: OrderedDict[tuple, float] = OrderedDict()


def free_space(
    water: Polygon, obstacles: Sequence[tuple[BaseGeometry, float]], water_margin_m: float
) -> BaseGeometry:
    """Where the hull centre may be: the water shrunk by ``water_margin_m``, minus each obstacle
    grown by its margin.

    Args:
        water: Water-bounds polygon (east-north metres).
        obstacles: ``(geometry, margin_m)`` pairs.
        water_margin_m: Distance to keep from the water edge (m).
    """
    inner = water.buffer(-water_margin_m, quad_segs=QUAD_SEGMENTS)
    grown = [geom.buffer(margin, quad_segs=QUAD_SEGMENTS) for geom, margin in obstacles]
    return inner.difference(shapely.union_all(grown)) if grown else inner


def _vertices(geometry: BaseGeometry) -> np.ndarray:
    parts = getattr(geometry, "geoms", [geometry])
    coords = [
        np.asarray(ring.coords)[:-1, :2]
        for p in parts
        if not p.is_empty
        for ring in (p.exterior, *p.interiors)
    ]
    return np.concatenate(coords) if coords else np.zeros((0, 2))


def _goal_samples(goal: BaseGeometry) -> np.ndarray:
    boundary = goal.boundary
    length = boundary.length
    n = int(min(GOAL_SAMPLES_MAX, max(8, math.ceil(length / GOAL_SAMPLE_SPACING_M))))
    points = shapely.line_interpolate_point(boundary, np.linspace(0.0, length, n, endpoint=False))
    return shapely.get_coordinates(points)


def shortest_path_length(free: BaseGeometry, start: tuple[float, float], goal_region: BaseGeometry) -> float:
    """Length (m) of the shortest path from ``start`` to ``goal_region`` inside ``free``.

    A start outside ``free`` (hugging a quay) first moves to the nearest free point; the detour is
    counted. Returns ``inf`` if the goal cannot be reached.
    """
    goal = goal_region.intersection(free)
    if goal.is_empty:
        return math.inf
    shapely.prepare(free)
    shapely.prepare(goal)
    start_pt = Point(start)
    lead_in = 0.0
    if not free.covers(start_pt):
        nearest = nearest_points(free, start_pt)[0]
        lead_in = start_pt.distance(nearest)
        start_pt = nearest
    if goal.covers(start_pt):
        return lead_in
    # Node 0 is the start; then obstacle corners (just outside the inflation); then goal samples.
    corners = _vertices(free.buffer(-NODE_OFFSET_M, quad_segs=QUAD_SEGMENTS))
    samples = _goal_samples(goal.buffer(-NODE_OFFSET_M, quad_segs=QUAD_SEGMENTS) if goal.area > 1.0 else goal)
    nodes = np.concatenate([[start_pt.coords[0]], corners, samples])
    is_goal = np.zeros(len(nodes), dtype=bool)
    is_goal[len(nodes) - len(samples) :] = True
    heuristic = shapely.distance(goal, shapely.points(nodes))
    best = np.full(len(nodes), math.inf)
    best[0] = 0.0
    closed = np.zeros(len(nodes), dtype=bool)
    heap: list[tuple[float, float, int]] = [(heuristic[0], 0.0, 0)]
    DIRECT = -1  # a heap entry meaning "reached the goal straight from a node"
    while heap:
        _, g, i = heapq.heappop(heap)
        if i == DIRECT or (i >= 0 and is_goal[i]):
            return lead_in + g
        if closed[i] or g > best[i]:
            continue
        closed[i] = True
        here = nodes[i]
        target = nearest_points(goal, Point(here))[0]
        if free.covers(shapely.linestrings([here, target.coords[0]])):
            heapq.heappush(heap, (g + heuristic[i], g + heuristic[i], DIRECT))
        open_idx = np.flatnonzero(~closed)
        if not len(open_idx):
            continue
        segments = np.stack([np.broadcast_to(here, (len(open_idx), 2)), nodes[open_idx]], axis=1)
        visible = shapely.covers(free, shapely.linestrings(segments))
        for j in open_idx[visible]:
            cost = g + float(np.hypot(*(nodes[j] - here)))
            if cost < best[j]:
                best[j] = cost
                heapq.heappush(heap, (cost + heuristic[j], cost, int(j)))
    return math.inf


def scene_free_space(scene: Scene, clearance_m: float) -> tuple[BaseGeometry, BaseGeometry]:
    """Free space and goal region of ``scene`` at time 0 (static objects and structures only)."""
    target = scene.target()
    candidates = set(scene.candidate_ids) - {target.id}
    obstacles: list[tuple[BaseGeometry, float]] = []
    for obj in scene.objects:
        if obj.role == "traffic" or (obj.route and obj.speed_mps > 0):
            continue
        margin = max(obj.standoff_m, clearance_m) if obj.id in candidates else clearance_m
        obstacles.append((obj.footprint(0.0), margin))
    obstacles += [(Polygon(s.polygon), clearance_m) for s in scene.structures]
    free = free_space(Polygon(scene.water_bounds), obstacles, clearance_m)
    goal = target.footprint(0.0).buffer(target.standoff_m, quad_segs=4 * QUAD_SEGMENTS)
    return free, goal


def shortest_path_m(
    scene: Scene, start: tuple[float, float] | None = None, clearance_m: float = 0.8
) -> float:
    """Shortest feasible path (m) from ``start`` (default: the scene's start) to the target's
    stand-off region, cached per scene content and start."""
    start_xy = (float(scene.start_pose[0]), float(scene.start_pose[1])) if start is None else start
    key = (
        scene.task,
        scene.layout,
        scene.distractors,
        scene.seed,
        scene.target_id,
        round(start_xy[0], 3),
        round(start_xy[1], 3),
        clearance_m,
        tuple((o.id, round(o.east_m, 3), round(o.north_m, 3)) for o in scene.objects),
    )
    if key in _cache:
        _cache.move_to_end(key)
        return _cache[key]
    free, goal = scene_free_space(scene, clearance_m)
    length = shortest_path_length(free, start_xy, goal)
    _cache[key] = length
    if len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return length
