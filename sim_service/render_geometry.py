"""Flat (vectorised) meshes of objects and structures, and polygon clipping in the camera frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.polygon import orient

from sim_service.render_models import Model, build_model
from sim_service.world import SceneObject, Structure

#: Polygons are clipped to |x| <= GUARD * z (camera frame) so pixel coordinates stay small.
GUARD = 3.0


@dataclass
class FlatMesh:
    """All faces of one object (or all walls of the scene) as flat arrays.

    Attributes:
        vertices: (V, 3) body-frame (or world) points, metres.
        starts: (F + 1,) offsets of each face's vertices in ``vertices``.
        normals: (F, 3) outward unit normals.
        centroids: (F, 3) face centroids.
        colours: per-face colour names.
        part: (F,) part index of each face.
    """

    vertices: np.ndarray
    starts: np.ndarray
    normals: np.ndarray
    centroids: np.ndarray
    colours: list[str]
    part: np.ndarray
    piece: np.ndarray  # (F,) index of the convex single-colour run each face belongs to


@dataclass
class CompiledModel:
    mesh: FlatMesh | None
    spheres: list[tuple[int, np.ndarray, float, str]]  # (part index, centre, radius, colour)
    parts_on_deck: np.ndarray  # (P,) bool
    n_parts: int
    deck_m: float
    radius_m: float  # bounding radius about the body origin (horizontal)
    face_rgb: np.ndarray  # (F, 3) unlit palette colour of each face


def _flatten(
    faces: list[np.ndarray], normals: list[np.ndarray], colours: list[str], part: list[int], piece: list[int]
) -> FlatMesh:
    sizes = [len(f) for f in faces]
    return FlatMesh(
        piece=np.asarray(piece, dtype=np.int64),
        vertices=np.concatenate(faces).astype(float),
        starts=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
        normals=np.asarray(normals, dtype=float),
        centroids=np.asarray([f.mean(axis=0) for f in faces], dtype=float),
        colours=list(colours),
        part=np.asarray(part, dtype=np.int64),
    )


_MODEL_CACHE: dict[tuple, CompiledModel] = {}
#: Compiled models kept for reuse across scenes (models depend on shape, colour and palette only).
MODEL_CACHE_SIZE = 512


def compile_model(obj: SceneObject, palette: dict[str, tuple[int, int, int]]) -> CompiledModel:
    """Build and flatten the model of ``obj`` (cached); ``palette`` maps colour names to RGB."""
    key = (
        obj.category,
        obj.colour,
        obj.size_m,
        obj.width_m,
        obj.height_m,
        obj.id if obj.category == "container_ship" else "",
        tuple(sorted(palette.items())),
    )
    cached = _MODEL_CACHE.get(key)
    if cached is None:
        if len(_MODEL_CACHE) >= MODEL_CACHE_SIZE:
            _MODEL_CACHE.clear()
        cached = _MODEL_CACHE[key] = _compile(obj, palette)
    return cached


def _compile(obj: SceneObject, palette: dict[str, tuple[int, int, int]]) -> CompiledModel:
    model: Model = build_model(obj)
    faces, normals, colours, part_of, piece = [], [], [], [], []
    spheres = []
    for index, part in enumerate(model.parts):
        if part.sphere is not None:
            spheres.append((index, part.sphere[0], part.sphere[1], part.colours[0]))
            continue
        for k, colour in enumerate(part.colours):
            if not piece or k == 0 or not part.solid or colour != part.colours[k - 1]:
                piece.append(piece[-1] + 1 if piece else 0)
            else:
                piece.append(piece[-1])
        faces += part.faces
        normals += part.normals
        colours += list(part.colours)
        part_of += [index] * len(part.faces)
    mesh = _flatten(faces, normals, colours, part_of, piece) if faces else None
    return CompiledModel(
        mesh=mesh,
        spheres=spheres,
        parts_on_deck=np.array([p.on_deck for p in model.parts], dtype=bool),
        n_parts=len(model.parts),
        deck_m=model.deck_m,
        radius_m=0.5 * float(np.hypot(obj.size_m, obj.width_m)) + 0.1,
        face_rgb=np.asarray([palette[c] for c in mesh.colours], float).reshape(-1, 3)
        if mesh
        else np.zeros((0, 3)),
    )


@dataclass
class StructureMesh:
    """Every wall (vertical quad) and low top face of the scene's structures, world frame."""

    walls: np.ndarray  # (N, 4, 3)
    wall_normals: np.ndarray  # (N, 2) outward, horizontal
    wall_structure: np.ndarray  # (N,) index into ``structures``
    tops: list[np.ndarray]  # per structure: (k, 3) top polygon at its height
    structures: list[Structure]
    wall_rgb: np.ndarray | None = None  # (N, 3) lit wall colours, set by the renderer


def compile_structures(structures: list[Structure]) -> StructureMesh:
    walls, normals, owner, tops = [], [], [], []
    for index, structure in enumerate(structures):
        ring = np.asarray(orient(Polygon(structure.polygon), sign=1.0).exterior.coords)[:-1]
        h = structure.height_m
        for i in range(len(ring)):
            a, b = ring[i], ring[(i + 1) % len(ring)]
            edge = b - a
            length = float(np.hypot(*edge))
            if length < 1e-6:
                continue
            walls.append([[*a, 0.0], [*b, 0.0], [*b, h], [*a, h]])
            normals.append([edge[1] / length, -edge[0] / length])
            owner.append(index)
        tops.append(np.column_stack([ring, np.full(len(ring), h)]))
    return StructureMesh(
        walls=np.asarray(walls, dtype=float).reshape(-1, 4, 3),
        wall_normals=np.asarray(normals, dtype=float).reshape(-1, 2),
        wall_structure=np.asarray(owner, dtype=np.int64),
        tops=tops,
        structures=list(structures),
    )


def needs_clip(points_cam: np.ndarray, near: float) -> bool:
    """True when a camera-frame polygon leaves the near plane or the lateral guard band."""
    z = points_cam[:, 2]
    return bool(
        (z < near).any()
        or (np.abs(points_cam[:, 0]) > GUARD * z).any()
        or (np.abs(points_cam[:, 1]) > GUARD * z).any()
    )


def clip_polygon(points_cam: np.ndarray, near: float) -> np.ndarray:
    """Clip a camera-frame polygon (k, 3) to z >= near and the guard band (Sutherland-Hodgman).

    Returns:
        The clipped polygon (m, 3); m < 3 when nothing is left.
    """
    poly = points_cam.tolist()
    # planes as (a, b, c, d): a x + b y + c z + d >= 0 is kept
    for a, b, c, d in (
        (0.0, 0.0, 1.0, -near),
        (-1.0, 0.0, GUARD, 0.0),
        (1.0, 0.0, GUARD, 0.0),
        (0.0, -1.0, GUARD, 0.0),
        (0.0, 1.0, GUARD, 0.0),
    ):
        if not poly:
            break
        dist = [a * p[0] + b * p[1] + c * p[2] + d for p in poly]
        if min(dist) >= 0:
            continue
        out = []
        for i, p in enumerate(poly):
            j = (i + 1) % len(poly)
            di, dj = dist[i], dist[j]
            if di >= 0:
                out.append(p)
            if (di >= 0) != (dj >= 0):
                s = di / (di - dj)
                q = poly[j]
                out.append([p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1]), p[2] + s * (q[2] - p[2])])
        poly = out
    return np.asarray(poly, dtype=float).reshape(-1, 3)
