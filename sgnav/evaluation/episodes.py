"""Per-episode evaluation log records and their atomic on-disk store.

One :class:`EpisodeRecord` holds everything the metrics of paper section 4.3 need about one
episode: its outcome, path lengths, completion time, the grounded box at every semantic refresh
step next to the instructed target's ground-truth box, and the episode's predefined distractors.
Ground truth is read here only for evaluation; nothing here reaches a policy or a grounder.

While a run is going, records are stored one JSON file per episode, written to a temporary file,
flushed with ``fsync`` and moved into place with ``os.replace``: a killed run leaves either a whole
record or none, and ``--resume`` skips the records already present. A finished run also writes them
compressed, one ``records/<cell folder>.jsonl.xz`` per cell and policy seed (:func:`write_records`),
which is all ``sgnav eval report --from`` needs to rebuild the tables (:func:`read_records`; runs
written as ``.jsonl.gz`` stay readable).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import lzma
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.errors import ConfigError
from services.files import atomic_write_bytes, atomic_write_text
from services.geometry import Box, iou
from services.target_state import TargetState

#: A box ``(x1, y1, x2, y2)`` in pixels of the frame the ground truth was taken at.
BoxPx = Box

Outcome = Literal["success", "collision", "wrong_target", "out_of_bounds", "timeout"]
OUTCOMES: tuple[str, ...] = ("success", "collision", "wrong_target", "out_of_bounds", "timeout")

#: Distractor kinds: the three Exp-3 distractor types, the scene's other task targets (the
#: candidates whose stand-off entry ends an episode as ``wrong_target``), and the instructed target's
#: look-alikes among the other scene objects (same colour, or the same kind of object: navigation
#: mark or vessel; see ``sgnav.evaluation.episode_loop.distractor_refs``).
DistractorKind = Literal["colour", "shape", "semantic", "other_target", "lookalike"]
DISTRACTOR_KINDS: tuple[str, ...] = ("colour", "shape", "semantic", "other_target", "lookalike")

#: Minimum IoU for a grounded box to "correspond" to an object (STA, GA, target selection).
IOU_MATCH = 0.5


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RefreshRecord(_Record):
    """One semantic refresh step of an episode.

    ``grounded_box`` is the box the grounding source selected (None: nothing grounded);
    ``target_box`` and ``target_visible_fraction`` are the instructed target's ground truth in the
    same frame (the target's visibility); ``matched_id`` is the scene object the grounded box
    corresponds to by the ground truth (IoU >= :data:`IOU_MATCH` with its true box, the instructed
    target preferred), None when it matches no object; ``iou`` is the grounded box's IoU with the
    target's true box (None when either is missing), kept for auditing: the metrics recompute it
    from the two boxes.
    """

    step: int = Field(ge=0)
    grounded_box: BoxPx | None = None
    phrase: str | None = None
    score: float | None = None
    target_box: BoxPx | None = None
    target_visible_fraction: float = Field(default=0.0, ge=0.0, le=1.0)
    matched_id: str | None = None
    iou: float | None = Field(default=None, ge=0.0, le=1.0)


class DistractorRef(_Record):
    """A predefined distractor of an episode: scene object id and kind."""

    id: str
    kind: DistractorKind


class EpisodeRecord(_Record):
    """Everything evaluation keeps about one episode (distances in metres, times in seconds)."""

    key: str
    experiment_cell: str
    method: str
    variant: str = "full"
    task: int = Field(ge=1, le=3)
    layout: str = "A"
    distractors: str = "none"
    instruction_type: str = "seen"
    description: str
    policy_seed: int = Field(ge=0)
    episode_index: int = Field(ge=0)
    episode_seed: int = Field(ge=0)
    target_id: str
    outcome: Outcome
    wrong_target_id: str | None = None
    steps: int = Field(ge=0)
    completion_time_s: float = Field(ge=0.0)
    path_length_m: float = Field(ge=0.0)
    shortest_path_m: float | None = Field(default=None, ge=0.0)
    distractor_refs: list[DistractorRef] = Field(default_factory=list)
    refreshes: list[RefreshRecord] = Field(default_factory=list)
    #: (east, north) in metres, one point per refresh step and the last step.
    trajectory: list[tuple[float, float]] = Field(default_factory=list)
    start_pose: tuple[float, float, float] | None = None
    checkpoint: str = ""
    #: Scene protocol (``paper`` or ``randomised``) and the scene as placed: object id ->
    #: ``[east_m, north_m, heading_rad]`` at t = 0, the episode's current and wind drift (m/s).
    protocol: Literal["paper", "randomised"] = "paper"
    placements: dict[str, tuple[float, float, float]] = Field(default_factory=dict)
    current_mps: tuple[float, float] | None = None
    wind_drift_mps: tuple[float, float] | None = None
    collision_id: str | None = None

    @property
    def success(self) -> bool:
        return self.outcome == "success"


# --------------------------------------------------------------------------- box geometry
def identify(box: BoxPx | None, object_boxes: dict[str, BoxPx | None], target_id: str) -> str | None:
    """The object a grounded box corresponds to: the instructed target if IoU >= :data:`IOU_MATCH`,
    else the best-overlapping other object above that IoU, else None."""
    if box is None:
        return None
    target_box = object_boxes.get(target_id)
    if target_box is not None and iou(box, target_box) >= IOU_MATCH:
        return target_id
    best_id, best = None, IOU_MATCH
    for object_id, object_box in sorted(object_boxes.items()):
        if object_box is None or object_id == target_id:
            continue
        overlap = iou(box, object_box)
        if overlap >= best:
            best_id, best = object_id, overlap
    return best_id


def grounded_ids(record: EpisodeRecord) -> set[str]:
    """Every scene object some refresh of the episode grounded (by the ground truth: its box
    corresponds to the object's true box)."""
    return {r.matched_id for r in record.refreshes if r.grounded_box is not None and r.matched_id}


def box_from_z(z_t: Sequence[float], width: int, height: int) -> BoxPx | None:
    """The box a fresh z_t encodes (chi=1, age 0), in pixels of a ``width`` x ``height`` frame."""
    state = TargetState.from_vector(z_t)
    return state.box(width, height) if state.is_fresh else None


# --------------------------------------------------------------------------- keys and store
def cell_key(**fields: object) -> str:
    """A short stable hash of an episode cell's defining fields (sorted JSON, sha256)."""
    text = json.dumps(fields, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


class EpisodeStore:
    """One JSON file per episode under ``root/<cell key>/s<seed>_e<index>.json``, written atomically."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)

    def path(self, cell: str, policy_seed: int, episode_index: int) -> Path:
        return self.root / cell / f"s{policy_seed}_e{episode_index:04d}.json"

    def has(self, cell: str, policy_seed: int, episode_index: int) -> bool:
        return self.path(cell, policy_seed, episode_index).is_file()

    def write(self, cell: str, record: EpisodeRecord) -> Path:
        """Write ``record`` atomically (temp file, fsync, rename) and return its path."""
        path = self.path(cell, record.policy_seed, record.episode_index)
        return atomic_write_text(path, record.model_dump_json(), fsync=True)

    def read(self, cell: str, policy_seed: int, episode_index: int) -> EpisodeRecord:
        path = self.path(cell, policy_seed, episode_index)
        try:
            return EpisodeRecord.model_validate_json(path.read_text(encoding="utf-8"))
        except (OSError, ValidationError) as error:
            first = str(error).splitlines()[0]
            raise ConfigError(
                f"{path}: not a readable episode record ({first}); delete it and resume"
            ) from None

    def read_many(self, cell: str, policy_seed: int, episode_indices: Iterable[int]) -> list[EpisodeRecord]:
        return [self.read(cell, policy_seed, i) for i in episode_indices]

    def count(self) -> int:
        """Number of complete records under the root (temporary files are not counted)."""
        return sum(1 for _ in self.iter_paths())

    def iter_paths(self) -> Iterator[Path]:
        if not self.root.is_dir():
            return iter(())
        return (p for p in sorted(self.root.glob("*/s*_e*.json")))


# --------------------------------------------------------------------------- compressed records
#: Sub-folder of a run holding its compressed per-episode records.
RECORDS_DIR = "records"
#: xz: about a quarter smaller than gzip -9 on these records, which keeps full runs of both protocols
#: within the committed-records budget.
RECORDS_SUFFIX = ".jsonl.xz"
#: Suffixes of record files written before, still read.
LEGACY_RECORDS_SUFFIXES = (".jsonl.gz",)
#: xz preset: 6 with the extreme flag compresses these files as small as 9 does, with an 8 MiB
#: dictionary (a cell's file is a few MB) and 2x faster.
XZ_PRESET = 6 | lzma.PRESET_EXTREME


def record_files(root: Path) -> list[Path]:
    """The record files in ``root``, of every readable suffix."""
    return sorted(p for suffix in (RECORDS_SUFFIX, *LEGACY_RECORDS_SUFFIXES) for p in root.glob(f"*{suffix}"))


def record_file_stem(path: Path) -> str:
    """A record file's cell folder name (its name without the records suffix)."""
    for suffix in (RECORDS_SUFFIX, *LEGACY_RECORDS_SUFFIXES):
        if path.name.endswith(suffix):
            return path.name[: -len(suffix)]
    return path.stem


def write_records(path: Path, records: Sequence[EpisodeRecord]) -> Path:
    """Write ``records`` (one JSON line each, in episode order) as an xz file, atomically and
    byte-reproducibly (the xz container holds no timestamp or file name)."""
    lines = "".join(r.model_dump_json(exclude_none=True) + "\n" for r in records)
    data = lzma.compress(
        lines.encode("utf-8"), format=lzma.FORMAT_XZ, check=lzma.CHECK_CRC64, preset=XZ_PRESET
    )
    return atomic_write_bytes(path, data)


def read_record_file(path: Path) -> list[EpisodeRecord]:
    """The records of one ``.jsonl.xz`` (or legacy ``.jsonl.gz``) file."""
    opener = gzip.open if path.name.endswith(LEGACY_RECORDS_SUFFIXES) else lzma.open
    try:
        with opener(path, "rt", encoding="utf-8") as handle:
            return [EpisodeRecord.model_validate_json(line) for line in handle if line.strip()]
    except (OSError, EOFError, lzma.LZMAError, ValidationError) as error:
        first = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise ConfigError(f"{path}: not a readable episode-record file ({first})") from None


def read_records(folder: Path) -> list[EpisodeRecord]:
    """Every record under ``folder`` (a run folder with ``records/``, or the records folder itself)."""
    folder = Path(folder)
    root = folder / RECORDS_DIR if (folder / RECORDS_DIR).is_dir() else folder
    files = record_files(root)
    if not files:
        raise ConfigError(f"{folder}: no {RECORDS_DIR}/*{RECORDS_SUFFIX} episode records")
    return [record for path in files for record in read_record_file(path)]
