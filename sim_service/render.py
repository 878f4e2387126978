"""The onboard camera renderer (numpy + OpenCV, no GL) and its per-frame ground truth.

Per frame: sky and still sea (precomputed per episode), object reflections, moving waves and sun
glint, then structures and objects as projected 3-D primitives in painter's order (far to near),
so occlusion is real. Objects are ordered by distance; a structure wall is drawn after every
object behind its plane that it overlaps in the image, and before the others. An id mask is
drawn alongside (object ``i`` as ``i + 1``, structures as 255): truth boxes come from the pixels
actually drawn, and visible fraction = visible pixels / pixels of the object drawn alone on an
image without edges.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from shapely.geometry import Point

from services.errors import ConfigError
from sim_service.camera import CameraConfig, PinholeCamera
from sim_service.render_background import SeaSky
from sim_service.render_geometry import GUARD, StructureMesh, clip_polygon, compile_model, compile_structures
from sim_service.render_objects import AMBIENT, DIFFUSE, DrawnObject, ObjectBatch
from sim_service.truth import FrameTruth, ObjectTruth
from sim_service.world import Pose, Scene

STRUCTURE_ID = 255
MAX_OBJECTS = 254
#: Share of an object's colour in its reflection (the rest is the water's).
REFLECTION_MIX = 0.32
#: Larger silhouettes are rasterised at reduced scale to count their unoccluded pixels.
SILHOUETTE_MAX_PIXELS = 250_000


@dataclass
class _Wall:
    """A projected structure face (a wall, or the top of a structure lower than the eye)."""

    poly: np.ndarray
    rgb: tuple[int, int, int] | None
    key: float  # distance, for ordering among structure faces
    owner: int
    point: np.ndarray | None = None  # a point of the wall (east, north); None for tops
    normal: np.ndarray | None = None
    rank: int = 0


@dataclass
class _SceneCache:
    scene: Scene
    sky: SeaSky
    objects: ObjectBatch
    structures: StructureMesh
    palette: dict[str, np.ndarray]
    sun: np.ndarray
    footprints: dict  # every object's footprint edges, see _footprint_edges


class Renderer:
    """Renders the onboard camera of a scene; one instance per camera configuration."""

    def __init__(self, camera: CameraConfig | None = None) -> None:
        self.config = camera or CameraConfig()
        self.camera = PinholeCamera(self.config)
        self._cache: _SceneCache | None = None

    # ------------------------------------------------------------------ public API
    def render(self, scene: Scene, pose: Pose, t: float = 0.0) -> tuple[np.ndarray, FrameTruth]:
        """Render the camera at ``pose`` (east_m, north_m, heading_rad) and time ``t`` (s).

        Returns:
            ``(frame, truth)``: frame (H, W, 3) uint8 RGB and its ground truth.
        """
        frame, mask, drawn = self._draw(scene, pose, t, colour=True)
        assert frame is not None
        return frame, self._truth(scene, pose, t, mask, drawn)

    def frame(self, scene: Scene, pose: Pose, t: float = 0.0) -> np.ndarray:
        """The frame of :meth:`render` alone, (H, W, 3) uint8 RGB: the same pixels, without the cost
        of the ground truth (for observers that must not, or need not, see it)."""
        frame, _, _ = self._draw(scene, pose, t, colour=True, with_truth=False)
        assert frame is not None
        return frame

    def truth_only(self, scene: Scene, pose: Pose, t: float = 0.0, only: str | None = None) -> FrameTruth:
        """Ground truth at ``pose`` and ``t`` without shading pixels (id mask only).

        ``only``: an object id; the truth then lists that object alone, with the same box, visible
        fraction and distance as the full truth gives it (the others are still drawn, as occluders),
        for a reader that needs one object (the Oracle's source during training).
        """
        index = None if only is None else scene.index_of(only)
        _, mask, drawn = self._draw(scene, pose, t, colour=False, counted=index)
        return self._truth(scene, pose, t, mask, drawn, index)

    def id_mask(self, scene: Scene, pose: Pose, t: float = 0.0) -> np.ndarray:
        """The id mask (H, W) uint8: object ``i`` of ``scene.objects`` as ``i + 1``,
        structures as 255, water and sky as 0."""
        return self._draw(scene, pose, t, colour=False)[1]

    # ------------------------------------------------------------------ caching
    def _prepare(self, scene: Scene) -> _SceneCache:
        if self._cache is not None and self._cache.scene is scene:
            return self._cache
        if len(scene.objects) > MAX_OBJECTS:
            raise ConfigError(
                f"scene has {len(scene.objects)} objects: the renderer draws at most {MAX_OBJECTS}"
            )
        sky = SeaSky(self.camera, scene.appearance)
        palette = {k: np.asarray(v, dtype=float) for k, v in scene.palette.items()}
        sun = sky.sun_direction()
        models = [compile_model(o, scene.palette) for o in scene.objects]
        structures = compile_structures(scene.structures)
        shade = AMBIENT + DIFFUSE * np.maximum(structures.wall_normals @ sun[:2], 0.0)
        wall_colours = [palette[scene.structures[i].colour] for i in structures.wall_structure]
        structures.wall_rgb = np.array(wall_colours, dtype=float).reshape(-1, 3) * shade[:, None]
        self._cache = _SceneCache(
            scene=scene,
            sky=sky,
            objects=ObjectBatch(scene, models, self.camera, palette, sun, sky.haze_rgb),
            structures=structures,
            palette=palette,
            sun=sun,
            footprints=_footprint_edges(scene),
        )
        return self._cache

    # ------------------------------------------------------------------ structures
    def _project(self, points_cam: np.ndarray) -> np.ndarray | None:
        pts = clip_polygon(points_cam, self.config.near_m)
        return np.rint(self.camera.project(pts)).astype(np.int32) if len(pts) >= 3 else None

    def _structures(
        self, cache: _SceneCache, rot: np.ndarray, origin: np.ndarray, colour: bool
    ) -> list[_Wall]:
        mesh, batch, cam = cache.structures, cache.objects, self.camera
        out: list[_Wall] = []
        near, half = self.config.near_m, cam.cx / cam.fx
        if len(mesh.walls):
            walls = mesh.walls - origin
            a, ab = walls[:, 0, :2], walls[:, 1, :2] - walls[:, 0, :2]
            s = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-9), 0, 1)
            dist = np.hypot(*(a + s[:, None] * ab).T)
            pc = (walls.reshape(-1, 3) @ rot.T).reshape(-1, 4, 3)
            x, z = pc[:, :, 0], pc[:, :, 2]
            keep = (
                ((mesh.wall_normals * (a + 0.5 * ab)).sum(axis=1) < 0)
                & (z.max(axis=1) > near)
                & (dist < self.config.max_range_m)
                & ~(x > half * z + 1e-6).all(axis=1)
                & ~(x < -half * z - 1e-6).all(axis=1)
            )
            index = np.flatnonzero(keep)
            if len(index):
                clip = (
                    (z[index] < near)
                    | (np.abs(x[index]) > GUARD * z[index])
                    | (np.abs(pc[index, :, 1]) > GUARD * z[index])
                ).any(axis=1)
                zc = np.maximum(z[index], 1e-6)
                uv = np.stack([cam.cx + cam.fx * x[index] / zc, cam.cy + cam.fy * pc[index, :, 1] / zc], -1)
                uvi = np.rint(np.clip(uv, -1e6, 1e6)).astype(np.int32)
                rgbs = None
                if colour:
                    trans = np.exp(-cache.scene.appearance.haze_density_per_m * dist[index])[:, None]
                    rgbs = np.clip(mesh.wall_rgb[index] * trans + cache.sky.haze_rgb * (1 - trans), 0, 255)
                    rgbs = rgbs.astype(np.int64).tolist()
                for k, w in enumerate(index.tolist()):
                    poly = self._project(pc[w]) if clip[k] else uvi[k]
                    if poly is None:
                        continue
                    rgb = tuple(rgbs[k]) if rgbs is not None else None
                    out.append(
                        _Wall(
                            poly,
                            rgb,
                            float(np.hypot(*(a[w] + 0.5 * ab[w]))),
                            int(mesh.wall_structure[w]),
                            mesh.walls[w, 0, :2],
                            mesh.wall_normals[w],
                        )
                    )
        for index, top in enumerate(mesh.tops):
            structure = mesh.structures[index]
            if structure.height_m >= self.config.mount_height_m:
                continue  # seen from below: its top is hidden
            poly = self._project((top - origin) @ rot.T)
            if poly is None:
                continue
            near_m = float(np.hypot(*(top[:, :2] - origin[:2]).T).min())
            rgb = None
            if colour:
                shade = AMBIENT + DIFFUSE * max(0.0, float(cache.sun[2]))
                rgb = batch.haze(cache.palette[structure.colour] * shade * 1.08, near_m)
            out.append(_Wall(poly, rgb, near_m, index))
        return out

    def _order(
        self, cache: _SceneCache, drawn: list[DrawnObject], walls: list[_Wall]
    ) -> dict[int, list[_Wall]]:
        """Insertion rank of each structure face among the far-to-near objects."""
        if not walls:
            return {}
        centres = cache.objects.poses[[d.index for d in drawn], :2].reshape(-1, 2)
        u0 = np.array([d.bbox[0] for d in drawn])
        u1 = np.array([d.bbox[2] for d in drawn])
        owner_rank: dict[int, int] = {}
        for wall in walls:
            if wall.point is None:
                continue
            lo, hi = wall.poly[:, 0].min(), wall.poly[:, 0].max()
            behind = ((centres - wall.point) @ wall.normal < 0) & (u1 >= lo) & (u0 <= hi)
            wall.rank = int(np.flatnonzero(behind).max()) + 1 if behind.any() else 0
            owner_rank[wall.owner] = max(owner_rank.get(wall.owner, 0), wall.rank)
        layers: dict[int, list[_Wall]] = {}
        for wall in sorted(walls, key=lambda w: (-w.key, w.point is not None)):
            if wall.point is None:
                wall.rank = owner_rank.get(wall.owner, 0)  # a top goes with its walls
            layers.setdefault(wall.rank, []).append(wall)
        return layers

    # ------------------------------------------------------------------ frame
    def _draw(
        self,
        scene: Scene,
        pose: Pose,
        t: float,
        colour: bool,
        with_truth: bool = True,
        counted: int | None = None,
    ) -> tuple[np.ndarray | None, np.ndarray, list[DrawnObject]]:
        """Draw a frame. With ``colour``, into RGBA whose alpha channel is the id mask (one fill
        paints colour and id together); without, into the id mask alone, with the same fills.
        ``with_truth`` False skips counting each object's unoccluded pixels (truth only);
        ``counted`` counts them for that object index alone, and then only that object's pixels
        are right: what cannot change them is not drawn (see ``ObjectBatch.project``)."""
        cache = self._prepare(scene)
        rot, origin = self.camera.rotation(pose[2]), self.camera.origin(pose)
        drawn = cache.objects.project(pose, t, colour, only=counted)
        h, w = self.config.height, self.config.width
        if counted is not None and not drawn:  # the counted object is not drawn: nothing to show of it
            return None, np.zeros((h, w), np.uint8), drawn
        layers = self._order(cache, drawn, self._structures(cache, rot, origin, colour))
        if counted is not None:
            layers.pop(0, None)  # drawn before the counted object, first in ``drawn``: it paints over them
        if colour:
            canvas = np.empty((h, w, 4), np.uint8)
            cache.sky.draw_base(canvas, pose)
            for d in drawn:
                if d.reflection is not None:
                    polys, rgb = d.reflection
                    water = cache.sky.water_rgb(float(polys[0][:, 1].mean()))
                    mixed = REFLECTION_MIX * rgb + (1 - REFLECTION_MIX) * water
                    cv2.fillPoly(canvas, polys, (int(mixed[0]), int(mixed[1]), int(mixed[2]), 0))
            cache.sky.add_waves(canvas, pose, t)
            mask = canvas[:, :, 3]
        else:
            canvas = mask = np.zeros((h, w), np.uint8)
        for rank in range(len(drawn) + 1):
            for wall in layers.get(rank, ()):
                cv2.fillPoly(canvas, [wall.poly], (*wall.rgb, STRUCTURE_ID) if colour else STRUCTURE_ID)
            if rank == len(drawn):
                break
            d = drawn[rank]
            value = d.index + 1
            for part in d.parts:
                for rgb, polys in part.fills:
                    cv2.fillPoly(canvas, polys, (*rgb, value) if colour else value)
            if with_truth and (counted is None or d.index == counted):
                d.unoccluded_px = self._unoccluded(mask, d)
        if colour:
            return cv2.cvtColor(canvas, cv2.COLOR_RGBA2RGB), cv2.extractChannel(canvas, 3), drawn
        return None, mask, drawn

    def _unoccluded(self, mask: np.ndarray, d: DrawnObject) -> float:
        """Pixels of ``d`` with nothing in front and no image edge (counted as it is drawn)."""
        h, w = mask.shape
        x0, y0, x1, y1 = _roi(d.bbox, w, h)
        inside = d.bbox[0] >= 0 and d.bbox[1] >= 0 and d.bbox[2] < w and d.bbox[3] < h
        if not inside:  # cropped by the image edge: rasterise it alone
            return _silhouette_pixels(d)
        if x1 <= x0 or y1 <= y0:
            return 0.0
        return float(np.count_nonzero(mask[y0:y1, x0:x1] == d.index + 1))

    # ------------------------------------------------------------------ truth
    def _truth(
        self,
        scene: Scene,
        pose: Pose,
        t: float,
        mask: np.ndarray,
        drawn: list[DrawnObject],
        only: int | None = None,
    ) -> FrameTruth:
        h, w = mask.shape
        found: dict[int, tuple[tuple[int, int, int, int], float]] = {}
        for d in drawn:
            if only is not None and d.index != only:
                continue
            x0, y0, x1, y1 = _roi(d.bbox, w, h)
            if x1 <= x0 or y1 <= y0:
                continue
            hit = mask[y0:y1, x0:x1] == d.index + 1
            count = int(np.count_nonzero(hit))
            if count == 0:
                continue
            rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
            box = (x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]) + 1, y0 + int(rows[-1]) + 1)
            found[d.index] = (box, min(1.0, count / max(d.unoccluded_px, 1.0)))
        cache = self._prepare(scene)
        distances = _footprint_distances(cache, scene, pose, t, only)
        objects = []
        for i, obj in enumerate(scene.objects):
            if only is not None and i != only:
                continue
            box, fraction = found.get(i, (None, 0.0))
            objects.append(
                ObjectTruth(
                    id=obj.id,
                    category=obj.category,
                    colour=obj.colour,
                    size_m=obj.size_m,
                    box=box,
                    visible_fraction=fraction,
                    distance_m=distances[i],
                )
            )
        return FrameTruth(width=w, height=h, target_id=scene.target_id, objects=objects)


def _footprint_distances(
    cache: _SceneCache, scene: Scene, pose: Pose, t: float, only: int | None = None
) -> dict[int, float]:
    """Horizontal distance (m) from the camera to every object's footprint (0 inside it), by object
    index; ``only``: that object's alone (the same number, from the same per-edge arithmetic)."""
    edges = cache.footprints
    a, b, starts, movers = edges["a"], edges["b"], edges["starts"], edges["movers"]
    indexes: list[int] | range = range(len(scene.objects))
    if only is not None:
        lo, hi = edges["spans"][only]
        a, b, starts, indexes = a[lo:hi], b[lo:hi], np.zeros(1, np.int64), [only]
        movers = [(i, 0, hi - lo) for i, _, _ in movers if i == only]
    if movers:
        a, b = a.copy(), b.copy()
        for i, lo, hi in movers:
            outline = scene.objects[i].outline_world(t)
            a[lo:hi], b[lo:hi] = outline, np.roll(outline, -1, axis=0)
    p = np.array([pose[0], pose[1]])
    ab = b - a
    s = np.clip(((p - a) * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    nearest = np.minimum.reduceat(np.hypot(*(a + s[:, None] * ab - p).T), starts)
    out = dict(zip(indexes, nearest.tolist(), strict=True))
    for i, d in out.items():
        if d < scene.objects[i].size_m and scene.objects[i].footprint(t).contains(Point(*p)):
            out[i] = 0.0  # inside: only on a collision
    return out


def _footprint_edges(scene: Scene) -> dict:
    """Every object's footprint edges (a -> b, east-north) as flat arrays, for distances."""
    outlines = [o.outline_world(0.0) for o in scene.objects]
    sizes = [len(o) for o in outlines]
    starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
    movers = [(i, int(starts[i]), int(starts[i]) + sizes[i]) for i, o in enumerate(scene.objects) if o.moving]
    return {
        "a": np.concatenate(outlines),
        "b": np.concatenate([np.roll(o, -1, axis=0) for o in outlines]),
        "starts": starts,
        "spans": [(int(lo), int(lo) + size) for lo, size in zip(starts, sizes, strict=True)],
        "movers": movers,
    }


def _roi(bbox: np.ndarray, width: int, height: int) -> tuple[int, int, int, int]:
    """Integer image region (x0, y0, x1, y1), clipped to the image, holding pixel bbox ``bbox``."""
    return (
        max(int(math.floor(bbox[0])), 0),
        max(int(math.floor(bbox[1])), 0),
        min(int(math.ceil(bbox[2])) + 1, width),
        min(int(math.ceil(bbox[3])) + 1, height),
    )


def _silhouette_pixels(drawn: DrawnObject) -> float:
    """Pixels the object covers drawn alone, fill call for fill call, on an edgeless image."""
    x0, y0 = math.floor(drawn.bbox[0]), math.floor(drawn.bbox[1])
    width = int(math.ceil(drawn.bbox[2])) - x0 + 2
    height = int(math.ceil(drawn.bbox[3])) - y0 + 2
    scale = min(1.0, math.sqrt(SILHOUETTE_MAX_PIXELS / max(width * height, 1)))
    canvas = np.zeros((int(height * scale) + 2, int(width * scale) + 2), np.uint8)
    offset = np.array([x0, y0], dtype=np.int32)
    for part in drawn.parts:
        for _, polys in part.fills:
            if scale == 1.0:
                shifted = [p - offset for p in polys]
            else:
                shifted = [np.rint((p - offset) * scale).astype(np.int32) for p in polys]
            cv2.fillPoly(canvas, shifted, 1)
    return float(np.count_nonzero(canvas)) / (scale * scale)
