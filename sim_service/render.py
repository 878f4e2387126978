"""The onboard camera renderer (numpy + OpenCV, no GL) and its per-frame ground truth.

Per frame: sky and still sea (precomputed per episode), object reflections, moving waves and sun
glint, then structures and objects as projected 3-D primitives in painter's order (far to near),
so occlusion is real. Objects are ordered by distance; a structure wall is drawn after every
object behind its plane that it overlaps in the image, and before the others. An id mask is
drawn alongside (objects 1..254, structures 255): truth boxes come from the pixels actually
drawn, and visible fraction = visible pixels / pixels of the object drawn alone on an unbounded
image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from shapely.geometry import Point

from services.errors import ConfigError
from sim_service.camera import CameraConfig, PinholeCamera
from sim_service.render_background import SeaSky
from sim_service.render_geometry import (
    GUARD,
    CompiledModel,
    StructureMesh,
    clip_polygon,
    compile_model,
    compile_structures,
)
from sim_service.render_models import sphere_outline
from sim_service.truth import FrameTruth, ObjectTruth
from sim_service.world import Pose, Scene

STRUCTURE_ID = 255
MAX_OBJECTS = 254
AMBIENT, DIFFUSE = 0.52, 0.55
#: Shades are rounded to this step so that faces of one part share few fill calls.
SHADE_STEP = 0.12
#: Reflections: share of the object's colour in the water, and the farthest reflected object.
REFLECTION_MIX, REFLECTION_RANGE_M = 0.38, 160.0
#: Larger silhouettes are rasterised at reduced scale to count their unoccluded pixels.
SILHOUETTE_MAX_PIXELS = 250_000
#: Objects less tall than this on screen (pixels) get one shade per colour (fewer fill calls).
FLAT_SHADE_PIXELS = 14
SPHERE_DISCS = ((1.0, 0.0, 0.62), (0.78, 0.18, 0.95), (0.3, 0.42, -1.0))  # radius, offset, shade


@dataclass
class _Drawn:
    """One object's projected geometry for this frame."""

    index: int
    rank_key: float
    #: Parts in drawing order: (polygons, colours, stacked); stacked parts (shaded sphere discs)
    #: overlap on purpose and are filled one polygon at a time, the first being the silhouette.
    parts: list[tuple[list[np.ndarray], list[tuple[int, int, int]], bool]] = field(default_factory=list)
    reflections: list[tuple[list[np.ndarray], tuple[int, int, int]]] = field(default_factory=list)
    u_range: tuple[float, float] = (math.inf, -math.inf)
    bbox: list[float] = field(default_factory=lambda: [math.inf, math.inf, -math.inf, -math.inf])

    def extend(self, bbox: np.ndarray) -> None:
        """Grow the pixel bbox by ``bbox`` = (u0, v0, u1, v1)."""
        self.bbox = [min(self.bbox[0], bbox[0]), min(self.bbox[1], bbox[1]),
                     max(self.bbox[2], bbox[2]), max(self.bbox[3], bbox[3])]


@dataclass
class _SceneCache:
    scene: Scene
    sky: SeaSky
    models: list[CompiledModel]
    structures: StructureMesh
    palette: dict[str, np.ndarray]
    sun: np.ndarray


class Renderer:
    """Renders the onboard camera of a scene; one instance per camera configuration."""

    def __init__(self, camera: CameraConfig | None = None) -> None:
        self.config = camera or CameraConfig()
        self.camera = PinholeCamera(self.config)
        self._cache: _SceneCache | None = None
        self._unit_circle = sphere_outline(20)

    # ------------------------------------------------------------------ public API
    def render(self, scene: Scene, pose: Pose, t: float = 0.0) -> tuple[np.ndarray, FrameTruth]:
        """Render the camera at ``pose`` (east_m, north_m, heading_rad) and time ``t`` (s).

        Returns:
            ``(frame, truth)``: frame (H, W, 3) uint8 RGB and its ground truth.
        """
        frame, mask, drawn = self._draw(scene, pose, t, colour=True)
        return frame, self._truth(scene, pose, t, mask, drawn)

    def truth_only(self, scene: Scene, pose: Pose, t: float = 0.0) -> FrameTruth:
        """Ground truth at ``pose`` and ``t`` without shading pixels (id mask only)."""
        _, mask, drawn = self._draw(scene, pose, t, colour=False)
        return self._truth(scene, pose, t, mask, drawn)

    # ------------------------------------------------------------------ caching
    def _prepare(self, scene: Scene) -> _SceneCache:
        if self._cache is not None and self._cache.scene is scene:
            return self._cache
        if len(scene.objects) > MAX_OBJECTS:
            raise ConfigError(f"scene has {len(scene.objects)} objects: the renderer draws at most "
                              f"{MAX_OBJECTS}")
        sky = SeaSky(self.camera, scene.appearance)
        self._cache = _SceneCache(
            scene=scene, sky=sky, models=[compile_model(o, scene.palette) for o in scene.objects],
            structures=compile_structures(scene.structures),
            palette={k: np.asarray(v, dtype=float) for k, v in scene.palette.items()},
            sun=sky.sun_direction(),
        )
        return self._cache

    # ------------------------------------------------------------------ colour helpers
    def _shade(self, cache: _SceneCache, colour: str, normal: np.ndarray, distance: float) -> tuple:
        shade = AMBIENT + DIFFUSE * max(0.0, float(normal @ cache.sun))
        shade = round(shade / SHADE_STEP) * SHADE_STEP
        return self._haze(cache, cache.palette[colour] * shade, distance)

    def _haze(self, cache: _SceneCache, rgb: np.ndarray, distance: float) -> tuple[int, int, int]:
        transmission = math.exp(-cache.scene.appearance.haze_density_per_m * distance)
        out = np.clip(rgb * transmission + cache.sky.haze_rgb * (1 - transmission), 0, 255)
        return (int(out[0]), int(out[1]), int(out[2]))

    # ------------------------------------------------------------------ projection
    def _project_mesh(self, verts_cam: np.ndarray, starts: np.ndarray, faces: np.ndarray
                      ) -> tuple[list[np.ndarray | None], np.ndarray]:
        """Pixel polygons (int32 (k, 2)) of ``faces`` (None: clipped away) and their bbox."""
        near = self.config.near_m
        z = verts_cam[:, 2]
        bad = (z < near) | (np.abs(verts_cam[:, 0]) > GUARD * z) | (np.abs(verts_cam[:, 1]) > GUARD * z)
        zc = np.maximum(z, 1e-6)
        uv = np.stack([self.camera.cx + self.camera.fx * verts_cam[:, 0] / zc,
                       self.camera.cy + self.camera.fy * verts_cam[:, 1] / zc], axis=1)
        uvi = np.rint(np.clip(uv, -1e6, 1e6)).astype(np.int32)
        out: list[np.ndarray | None] = []
        clipped = np.logical_or.reduceat(bad, starts[:-1])[faces] if bad.any() else np.zeros(len(faces), bool)
        extra = []
        bounds = starts.tolist()
        for f, clip in zip(faces.tolist(), clipped.tolist(), strict=True):
            a, b = bounds[f], bounds[f + 1]
            if clip:
                pts = clip_polygon(verts_cam[a:b], near)
                poly = np.rint(self.camera.project(pts)).astype(np.int32) if len(pts) >= 3 else None
                if poly is not None:
                    extra.append(poly)
            else:
                poly = uvi[a:b]
            out.append(poly)
        used = uvi[np.repeat(np.isin(np.arange(len(bounds) - 1), faces[~clipped]), np.diff(starts))]
        pts = np.concatenate([used, *extra]) if len(used) or extra else np.zeros((1, 2))
        return out, np.concatenate([pts.min(axis=0), pts.max(axis=0)])

    def _face_colours(self, cache: _SceneCache, base: np.ndarray, normals: np.ndarray,
                      distance: float) -> np.ndarray:
        """Lit, shade-quantised, hazed face colours (F, 3) int."""
        shade = AMBIENT + DIFFUSE * np.maximum(normals @ cache.sun, 0.0)
        shade = np.round(shade / SHADE_STEP) * SHADE_STEP
        transmission = math.exp(-cache.scene.appearance.haze_density_per_m * distance)
        rgb = base * (shade[:, None] * transmission) + cache.sky.haze_rgb * (1 - transmission)
        return np.clip(rgb, 0, 255).astype(np.int64)

    def _object(self, cache: _SceneCache, index: int, pose: Pose, t: float, rot: np.ndarray,
                origin: np.ndarray, colour: bool) -> _Drawn | None:
        obj, model = cache.scene.objects[index], cache.models[index]
        e, n, psi = obj.pose(t)
        rel = np.array([e, n, 0.0]) - origin
        distance = math.hypot(rel[0], rel[1])
        if distance - model.radius_m > self.config.max_range_m:
            return None
        centre = rot @ (rel + np.array([0.0, 0.0, 0.5 * obj.height_m]))
        reach = model.radius_m + obj.height_m
        half = self.camera.cx / self.camera.fx
        if centre[2] < -reach or abs(centre[0]) - reach > half * (centre[2] + reach):
            return None
        c, s = math.cos(psi), math.sin(psi)
        body = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        drawn = _Drawn(index=index, rank_key=distance)
        parts: dict[int, tuple[list, list, bool]] = {}
        mesh = model.mesh
        if mesh is not None:
            normals = mesh.normals @ body.T
            visible = np.flatnonzero((normals * (mesh.centroids @ body.T + rel)).sum(axis=1) < 0)
            verts = mesh.vertices @ (rot @ body).T + rot @ rel
            polys, bbox = self._project_mesh(verts, mesh.starts, visible)
            drawn.extend(bbox)
            if colour and bbox[3] - bbox[1] < FLAT_SHADE_PIXELS:
                normals = np.zeros_like(normals)  # small on screen: one shade per colour
            rgb = self._face_colours(cache, model.face_rgb[visible], normals[visible], distance) \
                if colour else None
            for k, (f, poly) in enumerate(zip(visible.tolist(), polys, strict=True)):
                if poly is None:
                    continue
                entry = parts.setdefault(int(mesh.part[f]), ([], [], False))
                entry[0].append(poly)
                if rgb is not None:
                    entry[1].append((int(rgb[k, 0]), int(rgb[k, 1]), int(rgb[k, 2])))
        for part, centre_b, radius, name in model.spheres:
            sphere = self._sphere(cache, centre_b, radius, name, body, rel, rot, colour, distance)
            if sphere is not None:
                parts[part] = (sphere[0], sphere[1], True)
                drawn.extend(np.concatenate([sphere[0][0].min(axis=0), sphere[0][0].max(axis=0)]))
        if not parts:
            return None
        eye_above_deck = self.config.mount_height_m > model.deck_m
        for p in sorted(parts, key=lambda p: (model.parts_on_deck[p] == eye_above_deck, p)):
            drawn.parts.append(parts[p])
        if colour and distance < REFLECTION_RANGE_M and drawn.bbox[3] - drawn.bbox[1] >= 3:
            # mirror the drawn polygons about the object's waterline row (flat-water reflection);
            # one fill for the whole object, in its first part's colour
            flip = 2 * int(round(self.camera.cy + self.camera.fy * (rot[1] @ rel) / max(rot[2] @ rel, 1e-6)))
            mirrored = []
            for polys, _, stacked in drawn.parts:
                for p in polys[:1] if stacked else polys:
                    q = p.copy()
                    q[:, 1] = flip - q[:, 1]
                    mirrored.append(q)
            drawn.reflections.append((mirrored, drawn.parts[0][1][0]))
        drawn.u_range = (drawn.bbox[0], drawn.bbox[2])
        return drawn

    def _sphere(self, cache: _SceneCache, centre_b: np.ndarray, radius: float, name: str,
                body: np.ndarray, rel: np.ndarray, rot: np.ndarray, colour: bool,
                distance: float) -> tuple[list[np.ndarray], list[tuple]] | None:
        """Shaded discs of a sphere, cut at the waterline; the first disc is its silhouette."""
        point = body @ centre_b + rel
        cam = rot @ point
        if cam[2] <= self.config.near_m + radius:
            return None
        u = self.camera.cx + self.camera.fx * cam[0] / cam[2]
        v = self.camera.cy + self.camera.fy * cam[1] / cam[2]
        r_px = self.camera.fx * radius / cam[2]
        water = rot @ np.array([point[0], point[1], rel[2]])
        v_water = self.camera.cy + self.camera.fy * water[1] / water[2]
        sun_cam = rot @ cache.sun
        light = np.array([sun_cam[0], sun_cam[1]])
        light = light / (np.linalg.norm(light) + 1e-9)
        polys, colours = [], []
        for scale, offset, shade in SPHERE_DISCS if colour else SPHERE_DISCS[:1]:
            pts = np.array([u, v]) + r_px * (scale * self._unit_circle + offset * light)
            pts[:, 1] = np.minimum(pts[:, 1], v_water)
            polys.append(np.rint(pts).astype(np.int32))
            if colour:
                rgb = cache.palette[name]
                rgb = rgb * shade if shade > 0 else 0.45 * rgb + 0.55 * np.array([255.0, 255, 255])
                colours.append(self._haze(cache, rgb, distance))
        return polys, colours

    # ------------------------------------------------------------------ structures
    def _structures(self, cache: _SceneCache, pose: Pose, rot: np.ndarray, origin: np.ndarray,
                    colour: bool) -> list[dict]:
        mesh = cache.structures
        if len(mesh.walls) == 0:
            return []
        walls = mesh.walls - origin
        mid = walls[:, :2, :2].mean(axis=1)
        front = (mesh.wall_normals * mid).sum(axis=1) < 0
        items = []
        cam = walls.reshape(-1, 3) @ rot.T
        cam = cam.reshape(-1, 4, 3)
        a, b = walls[:, 0, :2], walls[:, 1, :2]
        ab = b - a
        s = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-9), 0, 1)
        dist = np.hypot(*(a + s[:, None] * ab).T)
        for w in np.flatnonzero(front & (cam[:, :, 2].max(axis=1) > self.config.near_m)
                                & (dist < self.config.max_range_m)):
            poly = self._project_mesh(cam[w], np.array([0, 4]), np.array([0]))[0][0]
            if poly is None:
                continue
            structure = mesh.structures[mesh.wall_structure[w]]
            normal = np.array([*mesh.wall_normals[w], 0.0])
            rgb = self._shade(cache, structure.colour, normal, float(dist[w])) if colour else None
            items.append({"poly": poly, "rgb": rgb, "key": float(np.hypot(*mid[w])),
                          "owner": int(mesh.wall_structure[w]), "point": walls[w, 0, :2],
                          "normal": mesh.wall_normals[w]})
        for index, top in enumerate(mesh.tops):
            structure = mesh.structures[index]
            if structure.height_m >= self.config.mount_height_m:
                continue  # seen from below: its top is hidden
            pts = (top - origin) @ rot.T
            poly = self._project_mesh(pts, np.array([0, len(pts)]), np.array([0]))[0][0]
            if poly is None:
                continue
            near = float(np.hypot(*(top[:, :2] - origin[:2]).T).min())
            rgb = self._shade(cache, structure.colour, np.array([0.0, 0.0, 1.0]), near) if colour else None
            items.append({"poly": poly, "rgb": rgb, "key": near, "owner": index, "top": True})
        return items

    # ------------------------------------------------------------------ frame
    def _draw(self, scene: Scene, pose: Pose, t: float, colour: bool
              ) -> tuple[np.ndarray | None, np.ndarray, list[_Drawn]]:
        cache = self._prepare(scene)
        rot = self.camera.rotation(pose[2])
        origin = self.camera.origin(pose)
        drawn = [d for i in range(len(scene.objects))
                 if (d := self._object(cache, i, pose, t, rot, origin, colour)) is not None]
        drawn.sort(key=lambda d: -d.rank_key)  # far to near
        items = self._structures(cache, pose, rot, origin, colour)
        layers = self._order(scene, t, origin, drawn, items)
        h, w = self.config.height, self.config.width
        mask = np.zeros((h, w), np.uint8)
        frame = None
        if colour:
            frame = np.empty((h, w, 3), np.uint8)
            cache.sky.draw_base(frame, pose)
            for d in drawn:
                for polys, rgb in d.reflections:
                    row = max(min(int(p[:, 1].min()) for p in polys), 0)
                    water = cache.sky.water_rgb(row)
                    mixed = REFLECTION_MIX * np.asarray(rgb) + (1 - REFLECTION_MIX) * water
                    cv2.fillPoly(frame, polys, tuple(int(c) for c in mixed))
            cache.sky.add_waves(frame, pose, t)
        for rank in range(len(drawn) + 1):
            for item in layers.get(rank, ()):
                if frame is not None:
                    cv2.fillPoly(frame, [item["poly"]], item["rgb"])
                cv2.fillPoly(mask, [item["poly"]], STRUCTURE_ID)
            if rank == len(drawn):
                break
            d = drawn[rank]
            for polys, colours, stacked in d.parts:
                if frame is not None:
                    if stacked:
                        for poly, rgb in zip(polys, colours, strict=True):
                            cv2.fillPoly(frame, [poly], rgb)
                    else:
                        groups: dict[tuple, list[np.ndarray]] = {}
                        for poly, rgb in zip(polys, colours, strict=True):
                            groups.setdefault(rgb, []).append(poly)
                        for rgb, group in groups.items():
                            cv2.fillPoly(frame, group, rgb)
                cv2.fillPoly(mask, polys[:1] if stacked else polys, d.index + 1)
        return frame, mask, drawn

    def _order(self, scene: Scene, t: float, origin: np.ndarray, drawn: list[_Drawn],
               items: list[dict]) -> dict[int, list[dict]]:
        """Insertion rank of each structure item among the far-to-near objects."""
        if not items:
            return {}
        centres = np.array([scene.objects[d.index].position(t) for d in drawn]).reshape(-1, 2)
        u0 = np.array([d.u_range[0] for d in drawn])
        u1 = np.array([d.u_range[1] for d in drawn])
        rank_of_owner: dict[int, int] = {}
        layers: dict[int, list[dict]] = {}
        walls = [i for i in items if "top" not in i]
        for item in walls:
            lo, hi = item["poly"][:, 0].min(), item["poly"][:, 0].max()
            behind = ((centres - item["point"]) @ item["normal"] < 0) & (u1 >= lo) & (u0 <= hi)
            rank = int(np.flatnonzero(behind).max()) + 1 if behind.any() else 0
            item["rank"] = rank
            rank_of_owner[item["owner"]] = max(rank_of_owner.get(item["owner"], 0), rank)
        for item in items:
            if "top" in item:
                item["rank"] = rank_of_owner.get(item["owner"], 0)
        for item in sorted(items, key=lambda i: (-i["key"], "top" not in i)):
            layers.setdefault(item["rank"], []).append(item)
        return layers

    # ------------------------------------------------------------------ truth
    def _truth(self, scene: Scene, pose: Pose, t: float, mask: np.ndarray,
               drawn: list[_Drawn]) -> FrameTruth:
        h, w = mask.shape
        found: dict[int, tuple[tuple[int, int, int, int] | None, float]] = {}
        for d in drawn:
            x0, y0 = max(int(math.floor(d.bbox[0])), 0), max(int(math.floor(d.bbox[1])), 0)
            x1, y1 = min(int(math.ceil(d.bbox[2])) + 1, w), min(int(math.ceil(d.bbox[3])) + 1, h)
            if x1 <= x0 or y1 <= y0:
                continue
            hit = mask[y0:y1, x0:x1] == d.index + 1
            count = int(np.count_nonzero(hit))
            if count == 0:
                continue
            rows, cols = np.flatnonzero(hit.any(axis=1)), np.flatnonzero(hit.any(axis=0))
            box = (x0 + int(cols[0]), y0 + int(rows[0]), x0 + int(cols[-1]) + 1, y0 + int(rows[-1]) + 1)
            found[d.index] = (box, min(1.0, count / max(_silhouette_pixels(d), 1.0)))
        camera = Point(pose[0], pose[1])
        objects = []
        for i, obj in enumerate(scene.objects):
            box, fraction = found.get(i, (None, 0.0))
            objects.append(ObjectTruth(
                id=obj.id, category=obj.category, colour=obj.colour, size_m=obj.size_m, box=box,
                visible_fraction=fraction, distance_m=float(obj.footprint(t).distance(camera)),
            ))
        return FrameTruth(width=w, height=h, target_id=scene.target_id, objects=objects)


def _silhouette_pixels(drawn: _Drawn) -> float:
    """Pixels the object covers drawn alone on an image without edges."""
    x0, y0 = math.floor(drawn.bbox[0]), math.floor(drawn.bbox[1])
    width = int(math.ceil(drawn.bbox[2])) - x0 + 2
    height = int(math.ceil(drawn.bbox[3])) - y0 + 2
    scale = min(1.0, math.sqrt(SILHOUETTE_MAX_PIXELS / max(width * height, 1)))
    canvas = np.zeros((max(int(height * scale) + 2, 1), max(int(width * scale) + 2, 1)), np.uint8)
    offset = np.array([x0, y0])
    for polys, _, stacked in drawn.parts:
        polys = polys[:1] if stacked else polys
        if scale == 1.0:
            shifted = [p - offset for p in polys]
        else:
            shifted = [np.rint((p - offset) * scale).astype(np.int32) for p in polys]
        cv2.fillPoly(canvas, shifted, 1)
    return float(np.count_nonzero(canvas)) / (scale * scale)
