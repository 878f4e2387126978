"""Per-frame ground truth of the onboard camera.

Only evaluation and the privileged Oracle source read it; grounding code and the SGNav
policy never do. ``FrameTruth.to_json()`` is the ``truth.json`` contract of ``sgnav sim snapshot``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any


@dataclass(frozen=True)
class ObjectTruth:
    """What the camera saw of one object.

    Attributes:
        id: scene object id.
        category: plain-English snake_case category ("patrol_boat").
        colour: colour name ("yellow").
        size_m: largest horizontal extent, metres.
        box: ``(x1, y1, x2, y2)`` pixels enclosing every drawn pixel of the object: ``x1, y1``
            the first column/row, ``x2, y2`` one past the last (so width = x2 - x1); None when
            no pixel of it is visible.
        visible_fraction: visible pixels / pixels the object would cover if nothing occluded it
            and the image had no edge (0..1).
        distance_m: horizontal distance from the camera to the object's footprint, metres.
        position_m: ``(east, north)`` of the object in the world at the frame's time, metres;
            None when the truth was made without it (see :meth:`FrameTruth.with_world`).
    """

    id: str
    category: str
    colour: str
    size_m: float
    box: tuple[int, int, int, int] | None
    visible_fraction: float
    distance_m: float
    position_m: tuple[float, float] | None = None

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "category": self.category,
            "colour": self.colour,
            "size_m": round(float(self.size_m), 3),
            "box": list(self.box) if self.box is not None else None,
            "visible_fraction": round(float(self.visible_fraction), 4),
            "distance_m": round(float(self.distance_m), 3),
            "position_m": [round(float(v), 3) for v in self.position_m]
            if self.position_m is not None
            else None,
        }


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one frame: image size, instructed target and every scene object.

    ``ego``: the camera's pose ``(east_m, north_m, heading_rad)`` (the ASV's), None when the truth
    was made without it.
    """

    width: int
    height: int
    target_id: str
    objects: list[ObjectTruth] = field(default_factory=list)
    ego: tuple[float, float, float] | None = None

    def with_world(self, scene: Any, pose: tuple[float, float, float], t: float = 0.0) -> FrameTruth:
        """This truth with every object's world position at time ``t`` and the camera pose filled in
        (``scene``: the ``sim_service.world.Scene`` the frame was rendered from)."""
        objects = [
            replace(o, position_m=tuple(float(v) for v in scene.get(o.id).position(t))) for o in self.objects
        ]
        return replace(self, objects=objects, ego=(float(pose[0]), float(pose[1]), float(pose[2])))

    def get(self, object_id: str) -> ObjectTruth:
        """The truth of ``object_id``.

        Raises:
            KeyError: no such object in the frame's scene.
        """
        for obj in self.objects:
            if obj.id == object_id:
                return obj
        raise KeyError(object_id)

    def target(self) -> ObjectTruth:
        """The instructed target's truth."""
        return self.get(self.target_id)

    def to_json(self) -> dict:
        """The ``truth.json`` document (issue 2's contract; ``position_m`` and ``ego`` from issue 11,
        null when unknown)."""
        ego = None
        if self.ego is not None:
            east, north, heading = (round(float(v), 4) for v in self.ego)
            ego = {"east": east, "north": north, "heading_rad": heading}
        return {
            "image": {"width": self.width, "height": self.height},
            "target_id": self.target_id,
            "ego": ego,
            "objects": [obj.to_json() for obj in self.objects],
        }
