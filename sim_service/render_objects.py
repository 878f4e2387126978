"""Scene objects as one batched mesh: per frame, every object is culled, lit, hazed and projected
with a handful of array operations; only the slicing into fill polygons is per face.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from sim_service.camera import PinholeCamera
from sim_service.render_geometry import GUARD, CompiledModel, clip_polygon
from sim_service.render_models import sphere_outline
from sim_service.world import Pose, Scene

AMBIENT, DIFFUSE = 0.52, 0.55
#: Shades are rounded to this step so that faces of one part share few fill calls.
SHADE_STEP = 0.12
#: Objects less tall than this on screen (pixels) get one shade per colour (fewer fill calls).
FLAT_SHADE_PIXELS = 32
#: Sphere shading discs: (radius scale, offset towards the light, shade; < 0: highlight).
SPHERE_DISCS = ((1.0, 0.0, 0.62), (0.78, 0.18, 0.95), (0.3, 0.42, -1.0))
SPHERE_VERTICES = 20
#: A polygon fill may touch pixels this far outside its corners' box (a safety margin; with
#: integer corners it stays inside): objects this far apart cannot touch each other's pixels.
FILL_REACH_PX = 2
#: Reflections are this much shorter than the object.
REFLECTION_SQUASH = 0.5

RGB = tuple[int, int, int]


@dataclass
class DrawnPart:
    """One part's pixel polygons: ``fills``, its (colour, polygons) fill calls in order (they
    also draw the id mask, so pixels and truth agree), and ``polys``, covering its outline."""

    polys: list[np.ndarray]
    fills: list[tuple[RGB, list[np.ndarray]]]


@dataclass
class DrawnObject:
    """One object's projected geometry for this frame."""

    index: int
    distance_m: float
    parts: list[DrawnPart] = field(default_factory=list)
    reflection: tuple[list[np.ndarray], np.ndarray] | None = None  # (polygons, colour RGB)
    bbox: np.ndarray = field(default_factory=lambda: np.array([np.inf, np.inf, -np.inf, -np.inf]))
    #: Pixels it covers with nothing in front and no image edge (set while drawing).
    unoccluded_px: float = 0.0

    def extend(self, polys: list[np.ndarray]) -> None:
        pts = np.concatenate(polys)
        self.bbox = np.concatenate(
            [np.minimum(self.bbox[:2], pts.min(axis=0)), np.maximum(self.bbox[2:], pts.max(axis=0))]
        )


def _fill_extent(parts: list[DrawnPart]) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) pixel corners of every fill polygon of ``parts``; (inf, -inf) when there are none."""
    polys = [poly for part in parts for _, group in part.fills for poly in group]
    if not polys:
        return np.full(2, np.inf), np.full(2, -np.inf)
    points = np.concatenate(polys)
    return points.min(axis=0), points.max(axis=0)


def _lit(base: np.ndarray, normals: np.ndarray, sun: np.ndarray) -> np.ndarray:
    shade = AMBIENT + DIFFUSE * np.maximum(normals @ sun, 0.0)
    return base * (np.round(shade / SHADE_STEP) * SHADE_STEP)[:, None]


class ObjectBatch:
    """Every object of one scene as flat arrays (world frame), for one camera."""

    def __init__(
        self,
        scene: Scene,
        models: list[CompiledModel],
        camera: PinholeCamera,
        palette: dict[str, np.ndarray],
        sun: np.ndarray,
        haze_rgb: np.ndarray,
    ) -> None:
        self.scene, self.models, self.camera = scene, models, camera
        self.palette, self.sun, self.haze_rgb = palette, sun, haze_rgb
        self._haze_list = [float(c) for c in haze_rgb]
        self.unit_circle = sphere_outline(SPHERE_VERTICES)
        objects = scene.objects
        self.poses = np.array([o.pose(0.0) for o in objects], dtype=float).reshape(-1, 3)
        self.movers = [i for i, o in enumerate(objects) if o.moving]
        self.heights = np.array([o.height_m for o in objects])
        self.body_rgb = np.array([palette[o.colour] for o in objects], dtype=float).reshape(-1, 3)
        self.radii = np.array([m.radius_m for m in models])
        eye = camera.config.mount_height_m
        verts, starts, normals, cents, owner, rank, lit, flat = [], [0], [], [], [], [], [], []
        pieces: list[np.ndarray] = []
        self.vert_range, self.face_range = [], []
        for i, model in enumerate(models):
            mesh = model.mesh
            v0, f0 = sum(len(v) for v in verts), len(owner)
            if mesh is not None:
                verts.append(mesh.vertices)
                starts += (mesh.starts[1:] + v0).tolist()
                normals.append(mesh.normals)
                cents.append(mesh.centroids)
                owner += [i] * len(mesh.colours)
                on_deck = model.parts_on_deck[mesh.part]
                # deck parts after the hull when the eye is above the deck, before it otherwise
                rank += ((on_deck != (eye > model.deck_m)) * 1000 + mesh.part).tolist()
                lit.append(model.face_rgb)
                pieces.append(mesh.piece + (int(pieces[-1].max()) + 1 if pieces else 0))
                flat.append(model.face_rgb * (AMBIENT + 0.5 * DIFFUSE))
            self.vert_range.append((v0, v0 + (len(mesh.vertices) if mesh else 0)))
            self.face_range.append((f0, len(owner)))
        self.body_verts = np.concatenate(verts) if verts else np.zeros((0, 3))
        self.body_normals = np.concatenate(normals) if normals else np.zeros((0, 3))
        self.body_cents = np.concatenate(cents) if cents else np.zeros((0, 3))
        self.starts = np.asarray(starts, dtype=np.int64)
        self.owner = np.asarray(owner, dtype=np.int64)
        self.rank = np.asarray(rank, dtype=np.int64)
        self.base_flat = np.concatenate(flat) if flat else np.zeros((0, 3))
        self.base_lit_body = np.concatenate(lit) if lit else np.zeros((0, 3))
        self.verts = self.body_verts.copy()
        self.normals = self.body_normals.copy()
        self.cents = self.body_cents.copy()
        for i in range(len(objects)):
            self._place(i, self.poses[i])
        self.base_lit = _lit(self.base_lit_body, self.normals, sun)
        self.spheres = {i: m.spheres for i, m in enumerate(models) if m.spheres}
        self._disc_rgb = {  # unhazed colour of each shading disc, per colour name
            name: [rgb * shade if shade > 0 else 0.45 * rgb + 0.55 * 255.0 for _, _, shade in SPHERE_DISCS]
            for name, rgb in palette.items()
        }
        # convex single-colour runs of faces ("pieces"), drawn as hulls when small on screen
        face_piece = np.concatenate(pieces) if pieces else np.zeros(0, np.int64)
        self.piece_f0 = np.flatnonzero(np.diff(face_piece, prepend=-1)) if len(face_piece) else face_piece
        piece_f1 = np.append(self.piece_f0[1:], len(face_piece)).astype(np.int64)
        self.piece_v = (
            np.column_stack([self.starts[self.piece_f0], self.starts[piece_f1]]).tolist()
            if len(face_piece)
            else []
        )
        self.piece_rank = self.rank[self.piece_f0].tolist() if len(face_piece) else []
        self.piece_single = ((piece_f1 - self.piece_f0) == 1).tolist() if len(face_piece) else []
        self.bounds = self.starts.tolist()
        piece_owner = self.owner[self.piece_f0] if len(face_piece) else face_piece
        self.piece_range = [
            (int(np.searchsorted(piece_owner, i)), int(np.searchsorted(piece_owner, i, "right")))
            for i in range(len(objects))
        ]

    def _place(self, i: int, pose: np.ndarray) -> None:
        """Move object ``i``'s slice of the world arrays to ``pose`` (east, north, heading)."""
        c, s = math.cos(pose[2]), math.sin(pose[2])
        body = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        shift = np.array([pose[0], pose[1], 0.0])
        (v0, v1), (f0, f1) = self.vert_range[i], self.face_range[i]
        self.verts[v0:v1] = self.body_verts[v0:v1] @ body.T + shift
        self.normals[f0:f1] = self.body_normals[f0:f1] @ body.T
        self.cents[f0:f1] = self.body_cents[f0:f1] @ body.T + shift

    # ------------------------------------------------------------------ per frame
    def project(self, pose: Pose, t: float, colour: bool, only: int | None = None) -> list[DrawnObject]:
        """Projected objects at camera ``pose`` and time ``t``, far to near.

        ``only``: an object index whose pixels alone matter (a one-object truth): the objects
        farther than it are left out, as it paints over all of them, so it comes first; [] when
        it is not drawn at all.
        """
        cam, cfg = self.camera, self.camera.config
        for i in self.movers:
            self.poses[i] = self.scene.objects[i].pose(t)
            self._place(i, self.poses[i])
            if colour:
                f0, f1 = self.face_range[i]
                self.base_lit[f0:f1] = _lit(self.base_lit_body[f0:f1], self.normals[f0:f1], self.sun)
        rot, origin = cam.rotation(pose[2]), cam.origin(pose)
        rel = np.column_stack([self.poses[:, :2] - origin[:2], np.full(len(self.poses), -origin[2])])
        distance = np.hypot(rel[:, 0], rel[:, 1])
        centre = (rel + np.column_stack([np.zeros((len(rel), 2)), 0.5 * self.heights])) @ rot.T
        reach = self.radii + self.heights
        half = cam.cx / cam.fx
        active = (
            (distance - self.radii <= cfg.max_range_m)
            & (centre[:, 2] >= -reach)
            & (np.abs(centre[:, 0]) - reach <= half * (centre[:, 2] + reach))
        )
        if not active.any():
            return []
        front = active[self.owner] & ((self.normals * (self.cents - origin)).sum(axis=1) < 0)
        vc = (self.verts - origin) @ rot.T
        z = vc[:, 2]
        bad = (z < cfg.near_m) | (np.abs(vc[:, 0]) > GUARD * z) | (np.abs(vc[:, 1]) > GUARD * z)
        zc = np.maximum(z, 1e-6)
        uv = np.column_stack([cam.cx + cam.fx * vc[:, 0] / zc, cam.cy + cam.fy * vc[:, 1] / zc])
        uvi = np.rint(np.clip(uv, -1e6, 1e6)).astype(np.int32)
        face_bad = np.logical_or.reduceat(bad, self.starts[:-1]) if len(self.starts) > 1 else bad[:0]
        keys = np.zeros(0, np.int64)
        piece_rgb: list[list[int]] = []
        on_screen = cam.fy * self.heights / np.maximum(centre[:, 2], 1e-3)
        flat_obj = (on_screen < FLAT_SHADE_PIXELS).tolist()
        piece_visible = np.logical_or.reduceat(front, self.piece_f0).tolist() if len(self.piece_f0) else []
        if len(self.owner):  # colours also group the fills of truth-only frames, identically
            flat = (on_screen < FLAT_SHADE_PIXELS)[self.owner][:, None]
            trans = np.exp(-self.scene.appearance.haze_density_per_m * distance)[self.owner][:, None]
            rgb = np.where(flat, self.base_flat, self.base_lit) * trans + self.haze_rgb * (1 - trans)
            rgb = np.clip(rgb, 0, 255).astype(np.int64)
            keys = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
            piece_rgb = rgb[self.piece_f0].tolist()
        if colour:  # reflections: waterline row and hazed body colour of every object
            water_rows = (cam.cy + cam.fy * (rel @ rot[1]) / np.maximum(rel @ rot[2], 1e-6)).tolist()
            trans = np.exp(-self.scene.appearance.haze_density_per_m * distance)[:, None]
            reflect_rgb = self.body_rgb * 0.8 * trans + self.haze_rgb * (1 - trans)
        sun_cam = rot @ self.sun
        light = sun_cam[:2] / (np.linalg.norm(sun_cam[:2]) + 1e-9)
        discs = np.concatenate(
            [scale * self.unit_circle + offset * light for scale, offset, _ in SPHERE_DISCS]
        )
        bounds = self.bounds
        has_verts = np.array([v1 > v0 for v0, v1 in self.vert_range])
        vstarts = np.array([v0 for v0, _ in self.vert_range])[has_verts]
        lo = np.full((len(self.poses), 2), np.inf)
        hi = np.full((len(self.poses), 2), -np.inf)
        any_bad = np.zeros(len(self.poses), bool)
        if len(vstarts):
            lo[has_verts] = np.minimum.reduceat(uvi, vstarts)
            hi[has_verts] = np.maximum.reduceat(uvi, vstarts)
            any_bad[has_verts] = np.logical_or.reduceat(bad, vstarts)
        boxes = np.hstack([lo, hi])
        order = np.flatnonzero(active)[np.argsort(-distance[active], kind="stable")].tolist()
        if only is not None:
            if not active[only]:
                return []
            order = order[order.index(only) :]
        out: list[DrawnObject] = []
        only_extent: tuple[np.ndarray, np.ndarray] | None = None
        for i in order:
            if only is not None and not out and i != only:
                return []  # the object of interest has nothing to draw: the nearer ones do not matter
            if out and only is not None and not any_bad[i]:  # nearer: built only if it may cover it
                if only_extent is None:
                    only_extent = _fill_extent(out[0].parts)
                placeholder = self._placeholder(
                    i, only_extent, boxes[i], front, rot, rel[i], discs, float(distance[i])
                )
                if placeholder is not None:
                    out += placeholder
                    continue
            drawn = DrawnObject(index=i, distance_m=float(distance[i]), bbox=boxes[i])
            if any_bad[i]:  # some vertex does not project: bound the drawn polygons instead
                drawn.bbox = np.array([np.inf, np.inf, -np.inf, -np.inf])
            if flat_obj[i] and not any_bad[i]:
                self._hull_parts(drawn, i, piece_visible, uvi, piece_rgb)
                self._spheres(drawn, i, rot, rel[i], discs, float(distance[i]))
                if drawn.parts:
                    if colour:
                        v0, v1 = self.vert_range[i]
                        self._reflect(drawn, water_rows[i], reflect_rgb[i], uvi[v0:v1] if v1 > v0 else None)
                    out.append(drawn)
                continue
            f0, f1 = self.face_range[i]
            faces = f0 + np.flatnonzero(front[f0:f1])
            parts: dict[int, tuple[list, dict]] = {}
            for f, rank, clip, key in zip(
                faces.tolist(),
                self.rank[faces].tolist(),
                face_bad[faces].tolist(),
                keys[faces].tolist(),
                strict=True,
            ):
                a, b = bounds[f], bounds[f + 1]
                if clip:
                    pts = clip_polygon(vc[a:b], cfg.near_m)
                    if len(pts) < 3:
                        continue
                    poly = np.rint(cam.project(pts)).astype(np.int32)
                else:
                    poly = uvi[a:b]
                entry = parts.setdefault(rank, ([], {}))
                entry[0].append(poly)
                entry[1].setdefault(key, []).append(poly)
            for rank in sorted(parts):
                polys, groups = parts[rank]
                fills = [(((k >> 16) & 255, (k >> 8) & 255, k & 255), g) for k, g in groups.items()]
                drawn.parts.append(DrawnPart(polys, fills))
                if any_bad[i]:
                    drawn.extend(polys)
            self._spheres(drawn, i, rot, rel[i], discs, float(distance[i]))
            if drawn.parts:
                if colour:
                    v0, v1 = self.vert_range[i]
                    self._reflect(
                        drawn, water_rows[i], reflect_rgb[i], None if any_bad[i] or v1 == v0 else uvi[v0:v1]
                    )
                out.append(drawn)
        return out

    def _placeholder(
        self,
        i: int,
        extent: tuple[np.ndarray, np.ndarray],
        box: np.ndarray,
        front: np.ndarray,
        rot: np.ndarray,
        rel: np.ndarray,
        discs: np.ndarray,
        distance: float,
    ) -> list[DrawnObject] | None:
        """Object ``i`` (all its vertices project, into ``box``) when none of its fills can reach
        the pixel ``extent`` (min, max corners): [] when it would draw nothing, else itself without
        parts, with the index and bbox it has when built, so structure faces keep their order.
        None when it may reach ``extent``: it must be built."""
        drawn = DrawnObject(index=i, distance_m=distance, bbox=box)
        self._spheres(drawn, i, rot, rel, discs, distance)  # they extend the bbox, as when built
        f0, f1 = self.face_range[i]
        if not drawn.parts and not front[f0:f1].any():
            return []  # no face towards the camera and no sphere: left out, as when built
        sphere_lo, sphere_hi = _fill_extent(drawn.parts)
        lo, hi = np.minimum(box[:2], sphere_lo), np.maximum(box[2:], sphere_hi)  # mesh fills: inside ``box``
        if (lo > extent[1] + 2 * FILL_REACH_PX).any() or (extent[0] > hi + 2 * FILL_REACH_PX).any():
            drawn.parts = []
            return [drawn]
        return None

    def _hull_parts(
        self, drawn: DrawnObject, i: int, piece_visible: list[bool], uvi: np.ndarray, rgb: list[list[int]]
    ) -> None:
        """Small on screen: every visible piece is one convex fill (a single face as it is);
        ``rgb`` holds every piece's colour."""
        p0, p1 = self.piece_range[i]
        parts: dict[int, list] = {}
        for p in range(p0, p1):
            if not piece_visible[p]:
                continue
            v0, v1 = self.piece_v[p]
            pts = uvi[v0:v1]
            hull = pts if self.piece_single[p] else cv2.convexHull(pts).reshape(-1, 2)
            parts.setdefault(self.piece_rank[p], []).append((tuple(rgb[p]), [hull]))
        for rank in sorted(parts):
            fills = parts[rank]
            drawn.parts.append(DrawnPart([f[1][0] for f in fills], fills))

    def _spheres(
        self, drawn: DrawnObject, i: int, rot: np.ndarray, rel: np.ndarray, discs: np.ndarray, distance: float
    ) -> None:
        """Shaded discs of each sphere of object ``i``, cut at the waterline; ``discs`` are the
        unit disc outlines (len(SPHERE_DISCS) * SPHERE_VERTICES, 2) offset towards the light."""
        cam = self.camera
        c, s = math.cos(self.poses[i][2]), math.sin(self.poses[i][2])
        for part, centre_b, radius, name in self.spheres.get(i, ()):
            px = c * centre_b[0] - s * centre_b[1] + rel[0]
            py = s * centre_b[0] + c * centre_b[1] + rel[1]
            pz = centre_b[2] + rel[2]
            x = rot[0, 0] * px + rot[0, 1] * py + rot[0, 2] * pz
            y = rot[1, 0] * px + rot[1, 1] * py + rot[1, 2] * pz
            z = rot[2, 0] * px + rot[2, 1] * py + rot[2, 2] * pz
            if z <= cam.config.near_m + radius:
                continue
            u, v, r_px = cam.cx + cam.fx * x / z, cam.cy + cam.fy * y / z, cam.fx * radius / z
            # the waterline under the centre: same point at the water's height
            wy = y + rot[1, 2] * (rel[2] - pz)
            wz = z + rot[2, 2] * (rel[2] - pz)
            v_water = cam.cy + cam.fy * wy / wz
            pts = discs * r_px
            pts[:, 0] += u
            pts[:, 1] += v
            np.minimum(pts[:, 1], v_water, out=pts[:, 1])  # the water hides the lower cap
            polys = np.split(np.rint(pts).astype(np.int32), len(SPHERE_DISCS))
            fills = [(self.haze(self._disc_rgb[name][k], distance), [poly]) for k, poly in enumerate(polys)]
            drawn.parts.insert(min(part, len(drawn.parts)), DrawnPart([polys[0]], fills))
            drawn.extend([polys[0]])

    def _reflect(
        self, drawn: DrawnObject, water: float, colour: np.ndarray, points: np.ndarray | None
    ) -> None:
        """Mirror the object's outline about its waterline row (calm-water reflection).

        ``points``: its projected vertices when all project, else None (the drawn polygons).
        """
        if drawn.bbox[3] - drawn.bbox[1] < 3:
            return
        if points is None or len(points) < 3:
            points = np.concatenate([p for part in drawn.parts for p in part.polys])
        hull = cv2.convexHull(points).reshape(-1, 2)
        # ripples shorten a reflection: mirror about the waterline, squashed
        hull[:, 1] = np.rint(water + REFLECTION_SQUASH * (water - hull[:, 1])).astype(np.int32)
        drawn.reflection = ([hull], colour)

    def haze(self, rgb: np.ndarray, distance: float) -> RGB:
        """``rgb`` seen through ``distance`` metres of haze."""
        trans = math.exp(-self.scene.appearance.haze_density_per_m * distance)
        haze = self._haze_list
        return tuple(
            int(min(max(float(c) * trans + h * (1 - trans), 0.0), 255.0))  # type: ignore[return-value]
            for c, h in zip(rgb, haze, strict=True)
        )
