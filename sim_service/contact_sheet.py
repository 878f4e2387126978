"""A labelled grid of onboard-camera frames: every task over every layout and distractor set.

Columns are the three tasks; rows are layouts A-D without distractors, then layout A with each
Exp-3 distractor set. Each frame is taken from the snapshot's default pose, rendered at 640x480
and scaled down; a thin green box marks the instructed target's truth box.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim_service.snapshot import SnapshotConfig, encode_png, snapshot, write_outputs
from sim_service.world_data import TASK_IDS

ROWS: tuple[tuple[str, str], ...] = (
    ("A", "none"),
    ("B", "none"),
    ("C", "none"),
    ("D", "none"),
    ("A", "colour"),
    ("A", "shape"),
    ("A", "semantic"),
    ("A", "all"),
)
TASK_NAMES = {1: "magenta floating marker", 2: "large green buoy", 3: "yellow patrol boat"}
LABEL_PX = 18
BOX_RGB = (40, 255, 90)


class ContactSheetConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    out: Path
    seed: int = Field(default=0, ge=0)
    tile_width: int = Field(default=320, ge=96, le=640, description="pixels")


def _tile(task: int, layout: str, distractors: str, seed: int, width: int) -> np.ndarray:
    frame, truth, _ = snapshot(
        SnapshotConfig(task=task, layout=layout, distractors=distractors, seed=seed, out=Path("."))
    )
    scale = width / frame.shape[1]
    small = cv2.resize(frame, (width, round(frame.shape[0] * scale)), interpolation=cv2.INTER_AREA)
    box = truth.target().box
    if box is not None:
        x1, y1, x2, y2 = (round(v * scale) for v in box)
        cv2.rectangle(small, (x1 - 2, y1 - 2), (x2 + 1, y2 + 1), BOX_RGB, 1)
    label = np.full((LABEL_PX, width, 3), 24, np.uint8)
    text = f"{layout} | task {task}: {TASK_NAMES[task]} | distractors: {distractors}"
    cv2.putText(
        label,
        text,
        (4, LABEL_PX - 5),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.36 * width / 320,
        (235, 235, 235),
        1,
        cv2.LINE_AA,
    )
    return np.concatenate([label, small], axis=0)


def run(config: ContactSheetConfig) -> Path:
    """Render every tile (with a progress bar) and write the sheet atomically; returns its path."""
    from rich.progress import track

    jobs = [(task, layout, distractors) for layout, distractors in ROWS for task in TASK_IDS]
    tiles = [
        _tile(task, layout, distractors, config.seed, config.tile_width)
        for task, layout, distractors in track(jobs, description="rendering frames")
    ]
    columns = len(TASK_IDS)
    rows = [np.concatenate(tiles[i : i + columns], axis=1) for i in range(0, len(tiles), columns)]
    sheet = np.concatenate(rows, axis=0)
    config.out.parent.mkdir(parents=True, exist_ok=True)
    write_outputs({config.out: encode_png(sheet)})
    return config.out
