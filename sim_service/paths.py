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
#: Heuristic weight of :func:`reference_path`'s search (a path at most this times the shortest).
REFERENCE_GREED = 2.0
#: Slack (m) on a known upper bound, so rounding never prunes the optimal path.
BOUND_SLACK_M = 1e-6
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
    return shortest_path(free, start, goal_region)[0]


def shortest_path(
    free: BaseGeometry,
    start: tuple[float, float],
    goal_region: BaseGeometry,
    upper_bound_m: float = math.inf,
    greed: float = 1.0,
) -> tuple[float, list[tuple[float, float]]]:
    """:func:`shortest_path_length` and the path itself: ``(length_m, [start, ..., end])``.

    The polyline begins at ``start`` (then the nearest free point, if ``start`` is not free) and
    ends on the goal region; it is empty when the goal cannot be reached (length ``inf``).
    ``upper_bound_m``: the length of some known feasible path; edges that cannot lead to a path
    shorter than it are never tested (the same result, found faster). ``greed`` above 1 weights
    the heuristic (weighted A*): a feasible path, at most ``greed`` times the shortest, found
    with fewer expansions; for checking that a path exists, not for the metric.
    """
    goal = goal_region.intersection(free)
    if goal.is_empty:
        return math.inf, []
    shapely.prepare(free)
    shapely.prepare(goal)
    start_pt = Point(start)
    lead: list[tuple[float, float]] = [(float(start[0]), float(start[1]))]
    lead_in = 0.0
    if not free.covers(start_pt):
        nearest = nearest_points(free, start_pt)[0]
        lead_in = start_pt.distance(nearest)
        start_pt = nearest
        lead.append((float(nearest.x), float(nearest.y)))
    if goal.covers(start_pt):
        return lead_in, lead
    # Node 0 is the start; then obstacle corners (just outside the inflation); then goal samples.
    corners = _vertices(free.buffer(-NODE_OFFSET_M, quad_segs=QUAD_SEGMENTS))
    samples = _goal_samples(goal.buffer(-NODE_OFFSET_M, quad_segs=QUAD_SEGMENTS) if goal.area > 1.0 else goal)
    nodes = np.concatenate([[start_pt.coords[0]], corners, samples])
    is_goal = np.zeros(len(nodes), dtype=bool)
    is_goal[len(nodes) - len(samples) :] = True
    heuristic = shapely.distance(goal, shapely.points(nodes))
    rank = heuristic if greed == 1.0 else greed * heuristic  # what orders the search
    best = np.full(len(nodes), math.inf)
    best[0] = 0.0
    parent = np.full(len(nodes), -1, dtype=np.int64)
    closed = np.zeros(len(nodes), dtype=bool)
    heap: list[tuple[float, float, int]] = [(rank[0], 0.0, 0)]
    # A heap entry -1 - i means "reached the goal straight from node i" (below every node index,
    # so it pops before a node entry of equal cost, as a single marker would).
    direct_to: dict[int, tuple[float, float]] = {}

    def chain(i: int) -> list[tuple[float, float]]:
        out = []
        while i >= 0:
            out.append((float(nodes[i][0]), float(nodes[i][1])))
            i = int(parent[i])
        return lead[:-1] + out[::-1]

    while heap:
        _, g, i = heapq.heappop(heap)
        if i < 0:
            origin = -1 - i
            return lead_in + g, chain(origin) + [direct_to[origin]]
        if is_goal[i]:
            return lead_in + g, chain(i)
        if closed[i] or g > best[i]:
            continue
        closed[i] = True
        here = nodes[i]
        target = nearest_points(goal, Point(here))[0]
        if free.covers(shapely.linestrings([here, target.coords[0]])):
            direct_to[i] = (float(target.x), float(target.y))
            heapq.heappush(heap, (g + rank[i], g + heuristic[i], -1 - i))
        open_idx = np.flatnonzero(~closed)
        if upper_bound_m < math.inf and len(open_idx):
            reach = g + np.hypot(*(nodes[open_idx] - here).T) + heuristic[open_idx]
            open_idx = open_idx[reach <= upper_bound_m - lead_in + BOUND_SLACK_M]
        if not len(open_idx):
            continue
        segments = np.stack([np.broadcast_to(here, (len(open_idx), 2)), nodes[open_idx]], axis=1)
        visible = shapely.covers(free, shapely.linestrings(segments))
        for j in open_idx[visible]:
            cost = g + float(np.hypot(*(nodes[j] - here)))
            if cost < best[j]:
                best[j] = cost
                parent[j] = i
                heapq.heappush(heap, (cost + rank[j], cost, int(j)))
    return math.inf, []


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


def _coarse_obstacle(geometry: BaseGeometry, margin_m: float, round_radius: float | None) -> BaseGeometry:
    """``geometry`` grown by ``margin_m`` with few vertices, never smaller than the true buffer:
    a circumscribed octagon for a round footprint of ``round_radius``, else mitred corners."""
    if round_radius is not None:
        c = geometry.centroid
        r = (round_radius + margin_m) / math.cos(math.pi / 8)
        angles = np.arange(8) * (math.pi / 4) + math.pi / 8
        return Polygon(np.stack([c.x + r * np.cos(angles), c.y + r * np.sin(angles)], 1))
    return geometry.buffer(margin_m, join_style="mitre", mitre_limit=2.0)


def reference_path(
    scene: Scene, clearance_m: float, window_margin_m: float = 20.0
) -> tuple[float, list[tuple[float, float]]]:
    """A feasible path from the scene's start to the instructed target's stand-off region:
    ``(length_m, polyline)``, ``(inf, [])`` if there is none. For checking scenes, not for metrics.

    The planner of :func:`shortest_path_m` on a coarser, conservative free space: obstacles grown
    with few vertices (round footprints as circumscribed octagons, other corners mitred, so the
    free space is never larger than the exact one), only inside the bounding box of start and
    target grown by ``window_margin_m`` (a path that would have to leave it counts as none), with
    the straight run to the goal tried first, and a weighted-A* search (``REFERENCE_GREED``). The
    length is therefore an upper bound of the exact shortest path's at the same clearance.
    """
    from shapely.ops import unary_union

    start = (float(scene.start_pose[0]), float(scene.start_pose[1]))
    target = scene.target()
    tx0, ty0, tx1, ty1 = target.footprint(0.0).bounds
    m = window_margin_m
    window = shapely.box(
        min(start[0], tx0) - m, min(start[1], ty0) - m, max(start[0], tx1) + m, max(start[1], ty1) + m
    )
    reach = window.buffer(clearance_m + 10.0, join_style="mitre")
    candidates = set(scene.candidate_ids) - {target.id}
    grown: list[BaseGeometry] = []
    from sim_service.world_data import ROUND_CATEGORIES

    for obj in scene.objects:
        if obj.moving:
            continue
        footprint = obj.footprint(0.0)
        if not reach.intersects(footprint):
            continue
        margin = max(obj.standoff_m, clearance_m) if obj.id in candidates else clearance_m
        radius = obj.size_m / 2 if obj.category in ROUND_CATEGORIES else None
        grown.append(_coarse_obstacle(footprint, margin, radius))
    for structure in scene.structures:
        clipped = Polygon(structure.polygon).intersection(reach)
        if not clipped.is_empty:
            grown.append(_coarse_obstacle(clipped, clearance_m, None))
    water = Polygon(scene.water_bounds).intersection(window)
    inner = water.buffer(-clearance_m, join_style="mitre")
    free = inner.difference(unary_union(grown)) if grown else inner
    goal = target.footprint(0.0).buffer(target.standoff_m, quad_segs=QUAD_SEGMENTS)
    reachable = goal.intersection(free)
    if reachable.is_empty:
        return math.inf, []
    shapely.prepare(free)
    start_pt = Point(start)
    if free.covers(start_pt):
        end = nearest_points(reachable, start_pt)[0]
        if free.covers(shapely.linestrings([start, end.coords[0]])):
            return start_pt.distance(end), [start, (float(end.x), float(end.y))]
    return shortest_path(free, start, goal, greed=REFERENCE_GREED)


def shortest_path_m(
    scene: Scene, start: tuple[float, float] | None = None, clearance_m: float = 0.8
) -> float:
    """Shortest feasible path (m) from ``start`` (default: the scene's start) to the target's
    stand-off region, cached per scene content and start."""
    start_xy = (float(scene.start_pose[0]), float(scene.start_pose[1])) if start is None else start
    key = (
        scene.protocol,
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
    bound = _route_bound(scene, free, goal, start_xy) if scene.protocol == "randomised" else math.inf
    length = (
        shortest_path(free, start_xy, goal, bound)[0]
        if bound < math.inf
        else shortest_path_length(free, start_xy, goal)
    )
    _cache[key] = length
    if len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return length


def _route_bound(scene: Scene, free: BaseGeometry, goal: BaseGeometry, start: tuple[float, float]) -> float:
    """The length of the scene's reference route if it is a feasible path from ``start`` in
    ``free`` to ``goal`` (an upper bound of the shortest), else ``inf``."""
    route = scene.reference_route
    if len(route) < 2 or math.dist(route[0], start) > 1e-9:
        return math.inf
    line = shapely.linestrings(route)
    if not goal.buffer(1e-6).covers(Point(route[-1])) or not free.covers(line):
        return math.inf
    return float(line.length)


def direct_route_blockers(scene: Scene) -> list[str]:
    """The other candidates whose stand-off region the straight line from the start to the target's
    centre crosses (ids, in ``candidate_ids`` order).

    Entering such a region ends an episode as wrong target, and the boat's own sensing shows the
    object but not that it is a candidate, so these scenes ask for a detour the policy has to infer.
    Evaluation reads this (it is ground truth); nothing the policy sees does.
    """
    start = scene.start_pose[:2]
    centre = scene.get(scene.target_id).footprint(0.0).centroid
    line = shapely.LineString([start, (centre.x, centre.y)])
    blockers = []
    for candidate_id in scene.candidate_ids:
        if candidate_id == scene.target_id:
            continue
        candidate = scene.get(candidate_id)
        if line.distance(candidate.footprint(0.0)) < candidate.standoff_m:
            blockers.append(candidate_id)
    return blockers
