"""Schemas of the scene files in ``sim_service/data/`` and their loading.

The harbour is data: ``layouts/{A..D}.yaml`` (water, structures, objects, start zone),
``tasks.yaml`` (which object each task instructs and its instruction wordings),
``distractors.yaml`` (the Exp-3 distractor objects per task), ``appearance.yaml`` (colour
palette, per-category default dimensions and stand-off radii, per-episode randomisation ranges)
and ``randomised.yaml`` (the ``randomised`` protocol's ranges and, per layout, its start region,
basin axis, placement region, fixed objects and traffic lanes; only that protocol reads it).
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
#: The randomised protocol's file in a world folder (optional: without it only ``paper`` builds).
RANDOMISED_FILE = "randomised.yaml"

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
#: Scene protocols: ``paper`` (the paper's Tables 6 and 7 placements with small seeded jitter) and
#: ``randomised`` (every placement, the start pose, traffic and disturbances drawn per episode).
Protocol = Literal["paper", "randomised"]
PROTOCOLS: tuple[str, ...] = ("paper", "randomised")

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


# --------------------------------------------------------------------------- randomised.yaml
Range = tuple[float, float]


def _ordered_range(value: Range, name: str, low: float | None = None) -> Range:
    if value[0] > value[1]:
        raise ValueError(f"{name} [{value[0]}, {value[1]}] has low > high")
    if low is not None and value[0] < low:
        raise ValueError(f"{name} [{value[0]}, {value[1]}] must not go below {low}")
    return value


class LaneSpec(_Strict):
    """A traffic vessel's random lane: a closed route drawn per episode.

    The lane's centre is uniform in ``centre_region``; its first leg runs ``length_m`` across the
    basin (the basin axis + 90 deg, tilted by up to +-``tilt_deg``, in either direction); with a
    ``width_m`` above zero the route is a rectangle loop that far to the side, else the vessel
    runs the leg back and forth. The swept area must stay in the water and clear of structures,
    fixed objects and the start.
    """

    centre_region: list[Point]
    length_m: Range
    width_m: Range = (0.0, 0.0)
    tilt_deg: float = Field(default=10.0, ge=0, le=90)

    @field_validator("centre_region")
    @classmethod
    def _region(cls, value: list[Point]) -> list[Point]:
        return _check_polygon(value, "centre_region")

    @field_validator("length_m")
    @classmethod
    def _length(cls, value: Range) -> Range:
        _ordered_range(value, "length_m")
        if value[0] <= 0:
            raise ValueError(f"length_m [{value[0]}, {value[1]}] must be above 0")
        return value

    @field_validator("width_m")
    @classmethod
    def _width(cls, value: Range) -> Range:
        return _ordered_range(value, "width_m", low=0.0)


class RandomisedLayout(_Strict):
    """One layout's part of the randomised protocol (east-north metres, degrees CCW from east)."""

    #: Direction from the start region into the basin; start headings are drawn around it.
    basin_axis_deg: float
    #: The start position is uniform in this polygon (less the clearances).
    start_region: list[Point]
    #: Targets, look-alikes and clutter are placed uniformly in this polygon (less the clearances).
    placement_region: list[Point]
    #: Objects that keep their layout-file position (the paper's jitter): channel-gate buoys that
    #: define the corridor and large ships moored at the quays. Every other non-traffic object
    #: (targets, look-alikes, clutter) is placed at random.
    fixed: list[str] = []
    #: Traffic object id -> its random lane; every traffic object of the layout needs one.
    traffic: dict[str, LaneSpec] = {}

    @field_validator("start_region", "placement_region")
    @classmethod
    def _polygons(cls, value: list[Point]) -> list[Point]:
        return _check_polygon(value, "region")


class DisturbanceRanges(_Strict):
    """Per-episode current and wind of the randomised protocol (drawn by ``sim_service.dynamics``)."""

    current_mps: Range = (0.05, 0.25)
    wind_mps: Range = (2.0, 8.0)
    wind_drift_coeff: float = Field(default=0.03, ge=0, le=0.2)
    gust_std_mps: float = Field(default=0.05, ge=0)
    gust_time_constant_s: float = Field(default=5.0, gt=0)

    @field_validator("current_mps")
    @classmethod
    def _current(cls, value: Range) -> Range:
        _ordered_range(value, "current_mps", low=0.0)
        if value[1] > 2.0:
            raise ValueError(f"current_mps [{value[0]}, {value[1]}]: at most 2 m/s")
        return value

    @field_validator("wind_mps")
    @classmethod
    def _wind(cls, value: Range) -> Range:
        _ordered_range(value, "wind_mps", low=0.0)
        if value[1] > 30.0:
            raise ValueError(f"wind_mps [{value[0]}, {value[1]}]: at most 30 m/s")
        return value


class FeasibilitySpec(_Strict):
    """When a randomised episode counts as feasible (else it is resampled from the seed).

    A reference path (``sim_service.paths.reference_path``, searched within ``path_window_m`` of
    the box around start and target) from the start to the instructed target's stand-off region
    must exist keeping ``path_clearance_m`` from every static footprint,
    structure and the water edge and outside every other candidate's stand-off region, be at
    most ``max_path_m`` long, and the target must be in view from some point of it at least
    ``sight_before_goal_m`` before its end: within ``sight_range_m`` of the target's footprint,
    within +-``sight_fov_deg``/2 of the path's direction there, and with a 2-D line of sight to
    the target's centre that crosses no structure and no other static object's footprint.
    """

    path_clearance_m: float = Field(default=1.2, gt=0)
    #: The path is searched inside the bounding box of start and target grown by this (m).
    path_window_m: float = Field(default=20.0, gt=0)
    max_path_m: float = Field(default=120.0, gt=0)
    sight_range_m: float = Field(default=60.0, gt=0)
    sight_fov_deg: float = Field(default=70.0, gt=0, le=180)
    sight_before_goal_m: float = Field(default=5.0, ge=0)
    sight_step_m: float = Field(default=2.0, gt=0)


class RandomisedFile(_Strict):
    """``randomised.yaml``: the randomised protocol's ranges and its per-layout regions."""

    #: Start heading: uniform within +- this of the layout's basin axis (degrees).
    heading_range_deg: float = Field(default=90.0, ge=0, le=180)
    #: Centre distance (m) of each task target from the start position.
    target_distance_m: Range = (15.0, 75.0)
    #: Least footprint-to-footprint distance (m) between any two objects (traffic: its swept area).
    min_spacing_m: float = Field(default=3.0, ge=0)
    #: Least distance (m) from a placed footprint to any structure and to the water edge.
    structure_clearance_m: float = Field(default=3.0, ge=0)
    #: Least gap (m) between the stand-off regions of two candidates (task targets, distractors).
    candidate_gap_m: float = Field(default=1.0, ge=0)
    #: Least distance (m) from the start position to any footprint, swept area or stand-off region.
    start_clearance_m: float = Field(default=8.0, ge=0)
    #: Gap (m) between each Exp-3 distractor's stand-off region and the instructed target's.
    distractor_gap_m: Range = (1.0, 30.0)
    traffic_speed_mps: Range = (0.6, 2.4)
    disturbance: DisturbanceRanges = DisturbanceRanges()
    feasibility: FeasibilitySpec = FeasibilitySpec()
    #: World draws (start, traffic, targets) before giving up (each from its own sub-stream).
    attempts: int = Field(default=40, ge=1, le=1000)
    #: Draws of the distractors, look-alikes and clutter on one world before drawing a new world.
    rest_attempts: int = Field(default=4, ge=1, le=100)
    #: Position draws per object (and per lane) within one attempt.
    tries_per_object: int = Field(default=150, ge=1, le=10000)
    layouts: dict[str, RandomisedLayout]

    @field_validator("target_distance_m", "distractor_gap_m", "traffic_speed_mps")
    @classmethod
    def _ranges(cls, value: Range) -> Range:
        return _ordered_range(value, "range", low=0.0)

    @field_validator("traffic_speed_mps")
    @classmethod
    def _speed(cls, value: Range) -> Range:
        if value[0] <= 0 or value[1] > 15:
            raise ValueError(f"traffic_speed_mps [{value[0]}, {value[1]}]: must lie in (0, 15] m/s")
        return value


# --------------------------------------------------------------------------- loading
class WorldFiles(BaseModel):
    """Every scene file of one world folder, validated."""

    appearance: AppearanceFile
    tasks: TasksFile
    distractors: DistractorsFile
    layouts: dict[str, LayoutFile]
    #: None when the folder has no ``randomised.yaml`` (only the paper protocol is available).
    randomised: RandomisedFile | None = None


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
    randomised_path = folder / RANDOMISED_FILE
    stamp_paths = files + layout_paths + [randomised_path]
    stamp = max((p.stat().st_mtime for p in stamp_paths if p.exists()), default=0.0)
    cached = _CACHE.get(folder)
    if cached is not None and cached[0] == stamp:
        return cached[1]
    world = WorldFiles(
        appearance=load_file(AppearanceFile, files[0]),
        tasks=load_file(TasksFile, files[1]),
        distractors=load_file(DistractorsFile, files[2]),
        layouts={p.stem: load_file(LayoutFile, p) for p in layout_paths},
        randomised=load_file(RandomisedFile, randomised_path) if randomised_path.exists() else None,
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
    if world.randomised is not None:
        _check_randomised(world, world.randomised, str(randomised_path))
    _CACHE[folder] = (stamp, world)
    return world


def _check_randomised(world: WorldFiles, randomised: RandomisedFile, source: str) -> None:
    """Cross-file checks of ``randomised.yaml`` against the layouts it names."""
    for name, spec in randomised.layouts.items():
        layout = world.layouts.get(name)
        if layout is None:
            continue  # a layout without a file is simply never built
        ids = {o.id: o for o in layout.objects}
        for object_id in spec.fixed:
            if object_id not in ids:
                raise ConfigError(
                    f"{source}: layouts.{name}.fixed names '{object_id}', not an object of layout {name}"
                )
            if ids[object_id].role == "traffic":
                raise ConfigError(
                    f"{source}: layouts.{name}.fixed names traffic '{object_id}': give it a lane instead"
                )
        traffic = {o.id for o in layout.objects if o.role == "traffic"}
        for object_id in spec.traffic:
            if object_id not in traffic:
                raise ConfigError(
                    f"{source}: layouts.{name}.traffic names '{object_id}', "
                    f"not a traffic object of layout {name}"
                )
        missing = sorted(traffic - set(spec.traffic))
        if missing:
            raise ConfigError(f"{source}: layouts.{name}.traffic needs a lane for {missing}")


def scene_files(
    layout: str, distractors: str = "none", protocol: str = "paper", world_dir: Path | None = None
) -> list[Path]:
    """The scene files one scene is built from (for fingerprints that must change with them):
    the layout, tasks and appearance files, the distractor file when there are distractors and
    ``randomised.yaml`` under the randomised protocol."""
    root = Path(world_dir or DATA_DIR)
    files = [root / "layouts" / f"{layout}.yaml", root / "tasks.yaml", root / "appearance.yaml"]
    if distractors != "none":
        files.append(root / "distractors.yaml")
    if protocol == "randomised":
        files.append(root / RANDOMISED_FILE)
    return files
