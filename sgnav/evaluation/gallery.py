"""A gallery of grounding frames: one success and one episode of each failure kind.

Episodes are deterministic, so a stored episode is replayed with frame capture on to get its
camera frames (nothing is kept during the main run). Each gallery image is the replayed episode's
refresh frame with the grounded box and phrase drawn (green: the instructed target; red: anything
else); the instructed target's ground-truth box is drawn thin and white for reference.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from services.files import atomic_path
from sgnav.evaluation.episodes import OUTCOMES, EpisodeRecord, RefreshRecord

#: Box line width (pixels) and label font scale for the drawn frames.
LINE_PX = 2
FONT_SCALE = 0.4
#: Gallery frames are enlarged by this factor and get a caption strip this tall (pixels).
SCALE = 2
CAPTION_PX = 22


@dataclass(frozen=True)
class GalleryItem:
    """One gallery image and what it shows."""

    outcome: str
    path: Path
    record_key: str
    description: str
    step: int
    replay_matches: bool


def choose(records: Iterable[EpisodeRecord]) -> dict[str, EpisodeRecord]:
    """The first episode (by seed, then index) of each outcome among grounded-method records."""
    chosen: dict[str, EpisodeRecord] = {}
    for record in sorted(records, key=lambda r: (r.policy_seed, r.task, r.episode_index, r.key)):
        if record.method == "sgnav" and record.outcome not in chosen:
            chosen[record.outcome] = record
    return {o: chosen[o] for o in OUTCOMES if o in chosen}


def _frame_index(record: EpisodeRecord, outcome: str) -> int:
    """Which refresh to show: for a success the most confident one; for a wrong target the last one
    that grounded the object reached; for other failures the last one that grounded anything (else
    the last refresh)."""
    refreshes = record.refreshes
    if not refreshes:
        return 0
    if outcome == "success":
        scored = [(r.score or -1.0, i) for i, r in enumerate(refreshes)]
        return max(scored)[1]
    grounded = [i for i, r in enumerate(refreshes) if r.grounded_box is not None]
    if outcome == "wrong_target":
        wrong = [i for i in grounded if refreshes[i].matched_id == record.wrong_target_id]
        grounded = wrong or grounded
    return grounded[-1] if grounded else len(refreshes) - 1


def draw(frame: np.ndarray, refresh: RefreshRecord | None, result: Any, target_id: str) -> np.ndarray:
    """``frame`` (HxWx3 RGB) with the grounded box, its phrase and score, and the truth target box."""
    import cv2

    image = np.ascontiguousarray(frame.copy())
    h, w = image.shape[:2]
    if refresh is not None and refresh.target_box is not None:
        x1, y1, x2, y2 = (int(round(v)) for v in refresh.target_box)
        cv2.rectangle(image, (x1, y1), (x2, y2), (255, 255, 255), 1)
    target = getattr(result, "target", None)
    if target is not None:
        sx, sy = w / result.image.width, h / result.image.height
        x1, y1, x2, y2 = (int(round(v * s)) for v, s in zip(target.box, (sx, sy, sx, sy), strict=True))
        correct = refresh is not None and refresh.matched_id == target_id
        colour = (0, 200, 0) if correct else (230, 30, 30)
        cv2.rectangle(image, (x1, y1), (x2, y2), colour, LINE_PX)
        label = f"{target.phrase} {target.score:.2f}"
        cv2.putText(
            image,
            label,
            (max(0, x1), max(10, y1 - 4)),
            cv2.FONT_HERSHEY_SIMPLEX,
            FONT_SCALE,
            colour,
            1,
            cv2.LINE_AA,
        )
    else:
        cv2.putText(
            image,
            "no target grounded",
            (6, 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            FONT_SCALE,
            (230, 30, 30),
            1,
            cv2.LINE_AA,
        )
    return image


def captioned(image: np.ndarray, caption: str) -> np.ndarray:
    """``image`` enlarged by :data:`SCALE` with ``caption`` on a dark strip below it."""
    import cv2

    big = cv2.resize(image, (image.shape[1] * SCALE, image.shape[0] * SCALE), interpolation=cv2.INTER_NEAREST)
    strip = np.full((CAPTION_PX, big.shape[1], 3), 30, np.uint8)
    cv2.putText(
        strip, caption, (6, CAPTION_PX - 7), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (240, 240, 240), 1, cv2.LINE_AA
    )
    return np.vstack([big, strip])


def _write_png(path: Path, image: np.ndarray) -> None:
    import cv2

    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
            raise OSError(f"cannot write {tmp}")


def build(
    records: Sequence[EpisodeRecord],
    runner: Any,
    cells: dict[str, Any],
    out_dir: Path,
    record: bool = False,
) -> list[GalleryItem]:
    """Replay the chosen episodes with capture on and write one annotated frame per outcome.

    Args:
        records: Stored records to choose from.
        runner: The :class:`~sgnav.evaluation.episode_loop.EpisodeRunner` that made them.
        cells: Record key prefix (store folder) -> the cell the record belongs to.
        out_dir: Folder for ``<outcome>.png``.
        record: Also write the replayed episode as ``<outcome>.mcap`` (ROS 2 profile MCAP).
    """
    items: list[GalleryItem] = []
    for outcome, record in choose(records).items():
        folder = record.key.rsplit("/", 1)[0]
        cell = cells.get(folder)
        if cell is None:
            continue
        recording = out_dir / f"{outcome}.mcap" if record else None
        replay = runner.run(
            cell, record.policy_seed, record.episode_index, key=record.key, capture=True, record_to=recording
        )
        matches = replay.record.model_dump(exclude={"checkpoint"}) == record.model_dump(
            exclude={"checkpoint"}
        )
        which = _frame_index(replay.record, outcome)
        if not replay.frames:
            continue
        which = min(which, len(replay.frames) - 1)
        step, frame, result = replay.frames[which]
        refresh = next((r for r in replay.record.refreshes if r.step == step), None)
        path = out_dir / f"{outcome}.png"
        reached = f" {record.wrong_target_id}" if record.wrong_target_id else ""
        caption = f"{outcome}{reached} | task {record.task} | step {step} | '{record.description}'"
        _write_png(path, captioned(draw(frame, refresh, result, record.target_id), caption))
        items.append(GalleryItem(outcome, path, record.key, record.description, step, matches))
    return items
