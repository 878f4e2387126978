"""Per-episode evaluation log records and their atomic on-disk store.

One :class:`EpisodeRecord` holds everything the metrics of paper section 4.3 need about one
episode: its outcome, path lengths, completion time, the grounded box at every semantic refresh
step next to the instructed target's ground-truth box, and the episode's predefined distractors.
Ground truth is read here only for evaluation; nothing here reaches a policy or a grounder.

Records are stored one JSON file per episode, written to a temporary file, flushed with ``fsync``
and moved into place with ``os.replace``: a killed run leaves either a whole record or none, and
``--resume`` skips the records already present.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from services.errors import ConfigError
from services.files import atomic_write_text
from services.geometry import Box, iou
from services.target_state import TargetState

#: A box ``(x1, y1, x2, y2)`` in pixels of the frame the ground truth was taken at.
BoxPx = Box

Outcome = Literal["success", "collision", "wrong_target", "out_of_bounds", "timeout"]
OUTCOMES: tuple[str, ...] = ("success", "collision", "wrong_target", "out_of_bounds", "timeout")

#: Distractor kinds: the three Exp-3 distractor types, and the scene's other task targets (the
#: candidates whose stand-off entry ends an episode as ``wrong_target``).
DistractorKind = Literal["colour", "shape", "semantic", "other_target"]
DISTRACTOR_KINDS: tuple[str, ...] = ("colour", "shape", "semantic", "other_target")

#: Minimum IoU for a grounded box to "correspond" to an object (STA, GA, target selection).
IOU_MATCH = 0.5


class _Record(BaseModel):
    model_config = ConfigDict(extra="forbid")


class RefreshRecord(_Record):
    """One semantic refresh step of an episode.

    ``grounded_box`` is the box the grounding source selected (None: nothing grounded);
    ``target_box`` and ``target_visible_fraction`` are the instructed target's ground truth in the
    same frame; ``matched_id`` is the scene object the grounded box corresponds to (IoU >=
    :data:`IOU_MATCH`, the instructed target preferred), None when it matches no object.
    """

    step: int = Field(ge=0)
    grounded_box: BoxPx | None = None
    phrase: str | None = None
    score: float | None = None
    target_box: BoxPx | None = None
    target_visible_fraction: float = Field(default=0.0, ge=0.0, le=1.0)
    matched_id: str | None = None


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


def selected_object(record: EpisodeRecord) -> str | None:
    """The episode's final grounded target: the object the most refreshes with a grounded box
    corresponded to (a box matching no object votes for None); ties go to the one seen last.

    None when nothing was ever grounded.
    """
    votes = [r.matched_id for r in record.refreshes if r.grounded_box is not None]
    if not votes:
        return None
    counts = Counter(votes)
    top = max(counts.values())
    for vote in reversed(votes):
        if counts[vote] == top:
            return vote
    raise AssertionError("unreachable: a top vote exists")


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
