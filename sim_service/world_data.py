"""Schemas of the scene files in ``sim_service/data/`` and their loading.

The harbour is data: ``layouts/{A..D}.yaml`` (water, structures, objects, start zone),
``tasks.yaml`` (which object each task instructs and its instruction wordings),
``distractors.yaml`` (the Exp-3 distractor objects per task) and ``appearance.yaml`` (colour
palette, per-category default dimensions and stand-off radii, per-episode randomisation ranges).
A user may copy the folder, edit it and pass it as ``world_dir``. Every file is validated by the
pydantic models below; any error becomes a one-line ``ConfigError`` naming file and field.

Frames and units: east-north metres; headings in degrees in files (counter-clockwise from east,
the ENU convention), radians everywhere in code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from services.config import load_file
from services.errors import ConfigError

#: Packaged scene files.
DATA_DIR = Path(__file__).resolve().parent / "data"

Category = Literal[
    "buoy",
    "floating_marker",
    "cylinder_marker",
    "safe_water_mark",
    "patrol_boat",
    "tugboat",
    "container_ship",
    "cargo_ship",
    "tanker",
]
Colour = Literal["magenta", "red", "green", "yellow", "white", "black", "blue", "orange", "grey"]
StructureKind = Literal["land", "quay", "dock", "pier", "berth", "breakwater"]
DistractorSet = Literal["none", "colour", "shape", "semantic", "all"]

#: Categories drawn as round, upright bodies (their footprint is a circle of diameter size_m).
ROUND_CATEGORIES: frozenset[str] = frozenset(
    {"buoy", "floating_marker", "cylinder_marker", "safe_water_mark"}
)
VESSEL_CATEGORIES: frozenset[str] = frozenset(
    {"patrol_boat", "tugboat", "container_ship", "cargo_ship", "tanker"}
)
TASK_IDS: tuple[int, ...] = (1, 2, 3)
SINGLE_DISTRACTOR_SETS: tuple[str, ...] = ("colour", "shape", "semantic")

Point = tuple[float, float]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


def _check_polygon(points: list[Point], name: str) -> list[Point]:
    from shapely.geometry import Polygon

    if len(points) < 3:
        raise ValueError(f"{name} needs at least 3 [east, north] points, got {len(points)}")
    polygon = Polygon(points)
    if not polygon.is_valid or polygon.area <= 0:
        raise ValueError(f"{name} is not a simple polygon with positive area")
    return points


# --------------------------------------------------------------------------- appearance.yaml
class CategoryDefaults(_Strict):
    """Default dimensions (metres) of one category; layouts may override them per object."""

    size_m: float = Field(gt=0, description="largest horizontal extent (diameter or length)")
    height_m: float = Field(gt=0, description="top of the highest part above the water")
    width_m: float | None = Field(default=None, gt=0, description="beam of vessels; None: size_m")
    standoff_m: float = Field(gt=0, description="success radius from the footprint boundary")


class Randomisation(_Strict):
    """Per-episode ranges ([low, high]) drawn from the episode seed."""

    sun_azimuth_deg: tuple[float, float] = (0.0, 360.0)
    sun_elevation_deg: tuple[float, float] = (8.0, 50.0)
    wave_amplitude_m: tuple[float, float] = (0.05, 0.25)
    wave_direction_deg: tuple[float, float] = (0.0, 360.0)
    haze_density_per_m: tuple[float, float] = (0.002, 0.006)
    traffic_speed_jitter: float = Field(default=0.15, ge=0, lt=1, description="relative +-")

    @field_validator(
        "sun_azimuth_deg",
        "sun_elevation_deg",
        "wave_amplitude_m",
        "wave_direction_deg",
        "haze_density_per_m",
    )
    @classmethod
    def _ordered(cls, value: tuple[float, float]) -> tuple[float, float]:
        if value[0] > value[1]:
            raise ValueError(f"range [{value[0]}, {value[1]}] has low > high")
        return value


class AppearanceFile(_Strict):
    colours: dict[Colour, tuple[int, int, int]]
    categories: dict[Category, CategoryDefaults]
    randomisation: Randomisation = Randomisation()

    @model_validator(mode="after")
    def _complete(self) -> AppearanceFile:
        missing = set(Category.__args__) - set(self.categories)  # type: ignore[attr-defined]
        if missing:
            raise ValueError(f"categories missing: {sorted(missing)}")
        missing = set(Colour.__args__) - set(self.colours)  # type: ignore[attr-defined]
        if missing:
            raise ValueError(f"colours missing: {sorted(missing)}")
        for name, rgb in self.colours.items():
            if not all(0 <= c <= 255 for c in rgb):
                raise ValueError(f"colour {name} = {rgb}: channels must be 0..255")
        return self


# --------------------------------------------------------------------------- layouts/*.yaml
class StructureSpec(_Strict):
    id: str = Field(min_length=1)
    kind: StructureKind
    polygon: list[Point]
    height_m: float = Field(gt=0)
    colour: Colour = "grey"

    @field_validator("polygon")
    @classmethod
    def _polygon(cls, value: list[Point]) -> list[Point]:
        return _check_polygon(value, "polygon")


class ObjectSpec(_Strict):
    """One object as written in a layout file (dimensions default from appearance.yaml)."""

    id: str = Field(min_length=1)
    category: Category
    colour: Colour
    east: float
    north: float
    heading_deg: float = 0.0
    size_m: float | None = Field(default=None, gt=0)
    height_m: float | None = Field(default=None, gt=0)
    width_m: float | None = Field(default=None, gt=0)
    standoff_m: float | None = Field(default=None, gt=0)
    role: Literal["target_candidate", "clutter", "traffic"] = "clutter"
    #: The task (1..3) whose instructed target this object is; None for every other object.
    target_of_task: int | None = None
    route: list[Point] | None = None
    speed_mps: float = Field(default=0.0, ge=0, le=15)
    #: Placement jitter radius (metres); None: the layout's placement_jitter_m.
    jitter_m: float | None = Field(default=None, ge=0)

    @model_validator(mode="after")
    def _consistent(self) -> ObjectSpec:
        if self.target_of_task is not None and self.target_of_task not in TASK_IDS:
            raise ValueError(f"target_of_task {self.target_of_task} is not one of {TASK_IDS}")
        if (self.target_of_task is not None) != (self.role == "target_candidate"):
            raise ValueError("role 'target_candidate' and target_of_task go together")
        if self.role == "traffic" and (not self.route or len(self.route) < 2 or self.speed_mps <= 0):
            raise ValueError("traffic needs a route of >= 2 points and speed_mps > 0")
        return self


class StartSpec(_Strict):
    east: float
    north: float
    #: Heading (degrees, CCW from east); None: face the centroid of the three task targets.
    heading_deg: float | None = None
    position_jitter_m: float = Field(default=1.0, ge=0, le=10)
    heading_jitter_deg: float = Field(default=4.0, ge=0, le=30)


class LayoutFile(_Strict):
    name: str
    summary: str
    corridor_clearance_m: float = Field(gt=0)
    dock_topology: str
    obstacle_complexity: Literal["low", "medium", "high"]
    target_placement: str
    water_bounds: list[Point]
    start: StartSpec
    #: Sample feasible route (east-north) from the start to the Task-1 target's stand-off region.
    reference_route: list[Point] = Field(min_length=2)
    placement_jitter_m: float = Field(default=0.5, ge=0, le=5)
    structures: list[StructureSpec] = []
    objects: list[ObjectSpec]

    @field_validator("water_bounds")
    @classmethod
    def _bounds(cls, value: list[Point]) -> list[Point]:
        return _check_polygon(value, "water_bounds")

    @model_validator(mode="after")
    def _consistent(self) -> LayoutFile:
        ids = [o.id for o in self.objects] + [s.id for s in self.structures]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            raise ValueError(f"duplicate ids: {duplicates}")
        for task in TASK_IDS:
            count = sum(1 for o in self.objects if o.target_of_task == task)
            if count != 1:
                raise ValueError(f"exactly one object needs target_of_task: {task}, found {count}")
        return self


# --------------------------------------------------------------------------- tasks.yaml
class Instructions(_Strict):
    """The instruction wordings of one task (paper Table 5); ``seen`` is the training one."""

    seen: str = Field(min_length=1)
    synonym: str = Field(min_length=1)
    attribute: str = Field(min_length=1)
    context: str = Field(min_length=1)
    long: str = Field(min_length=1)


class TaskSpec(_Strict):
    name: str
    category: Category
    colour: Colour
    instructions: Instructions


class TasksFile(_Strict):
    tasks: dict[int, TaskSpec]

    @model_validator(mode="after")
    def _complete(self) -> TasksFile:
        if sorted(self.tasks) != list(TASK_IDS):
            raise ValueError(f"tasks must be exactly {list(TASK_IDS)}, got {sorted(self.tasks)}")
        return self


# --------------------------------------------------------------------------- distractors.yaml
class DistractorSpec(_Strict):
    """An Exp-3 distractor, placed relative to the instructed target as seen from the start.

    ``lateral_m`` is to the right of the start-to-target line of sight, ``depth_m`` beyond the
    target along it (negative: nearer than the target); ``heading_rel_deg`` is the heading
    relative to that line (0: pointing away from the start, -90: to the right).
    """

    category: Category
    colour: Colour
    lateral_m: float
    depth_m: float
    heading_rel_deg: float = 0.0
    size_m: float | None = Field(default=None, gt=0)
    height_m: float | None = Field(default=None, gt=0)
    width_m: float | None = Field(default=None, gt=0)
    standoff_m: float | None = Field(default=None, gt=0)


class DistractorsFile(_Strict):
    tasks: dict[int, dict[Literal["colour", "shape", "semantic"], DistractorSpec]]

    @model_validator(mode="after")
    def _complete(self) -> DistractorsFile:
        if sorted(self.tasks) != list(TASK_IDS):
            raise ValueError(f"tasks must be exactly {list(TASK_IDS)}, got {sorted(self.tasks)}")
        for task, sets in self.tasks.items():
            if sorted(sets) != sorted(SINGLE_DISTRACTOR_SETS):
                raise ValueError(f"task {task} needs distractor sets {list(SINGLE_DISTRACTOR_SETS)}")
        return self


# --------------------------------------------------------------------------- loading
class WorldFiles(BaseModel):
    """Every scene file of one world folder, validated."""

    appearance: AppearanceFile
    tasks: TasksFile
    distractors: DistractorsFile
    layouts: dict[str, LayoutFile]


_CACHE: dict[Path, tuple[float, WorldFiles]] = {}


def available_layouts(world_dir: Path | None = None) -> list[str]:
    """Layout names (file stems of ``layouts/*.yaml``) in ``world_dir`` (default: packaged)."""
    folder = Path(world_dir or DATA_DIR) / "layouts"
    return sorted(p.stem for p in folder.glob("*.yaml"))


def load_world(world_dir: Path | None = None) -> WorldFiles:
    """Load and validate every scene file of ``world_dir`` (default: the packaged data).

    Results are cached per folder and reloaded when a file changes.

    Raises:
        ConfigError: a file is missing, not YAML, or fails validation (message names the field).
    """
    folder = Path(world_dir or DATA_DIR).resolve()
    if not folder.is_dir():
        raise ConfigError(f"--world-dir {folder}: no such folder")
    files = [folder / n for n in ("appearance.yaml", "tasks.yaml", "distractors.yaml")]
    layout_paths = sorted((folder / "layouts").glob("*.yaml"))
    if not layout_paths:
        raise ConfigError(f"{folder / 'layouts'}: no layout files (*.yaml)")
    stamp = max((p.stat().st_mtime for p in files + layout_paths if p.exists()), default=0.0)
    cached = _CACHE.get(folder)
    if cached is not None and cached[0] == stamp:
        return cached[1]
    world = WorldFiles(
        appearance=load_file(AppearanceFile, files[0]),
        tasks=load_file(TasksFile, files[1]),
        distractors=load_file(DistractorsFile, files[2]),
        layouts={p.stem: load_file(LayoutFile, p) for p in layout_paths},
    )
    for name, layout in world.layouts.items():
        source = f"{folder}/layouts/{name}.yaml"
        if layout.name != name:
            raise ConfigError(f"{source}: field 'name' = {layout.name!r}: must equal the file name")
        for obj in layout.objects:
            task = world.tasks.tasks.get(obj.target_of_task or 0)
            if task is not None and (obj.category, obj.colour) != (task.category, task.colour):
                raise ConfigError(
                    f"{source}: object '{obj.id}' is task {obj.target_of_task}'s target but is a "
                    f"{obj.colour} {obj.category}; tasks.yaml wants a {task.colour} {task.category}"
                )
    _CACHE[folder] = (stamp, world)
    return world
