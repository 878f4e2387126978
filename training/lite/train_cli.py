"""``sgnav models train-lite``: train the lite backend's detector and crop model on simulator renders."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS, DEFAULT_WEIGHTS


def register(app: typer.Typer) -> None:
    """Add ``train-lite`` to the ``models`` group."""
    from training.lite.train import DEFAULT_WORK_DIR

    @app.command("train-lite")
    def train_lite(
        frames: Annotated[int, typer.Option(help="Rendered training frames (validation adds 15 %).")] = 3600,
        seed: Annotated[int, typer.Option(help="Seed of scenes, poses, randomisation and training.")] = 0,
        out: Annotated[
            Path, typer.Option(help="Crop-model weights file to write (atomically).")
        ] = DEFAULT_WEIGHTS,
        detector_out: Annotated[
            Path, typer.Option(help="Detector weights file to write (atomically).")
        ] = DEFAULT_DETECTOR_WEIGHTS,
        epochs: Annotated[int, typer.Option(help="Passes over the training crops (crop model).")] = 10,
        detector_epochs: Annotated[
            int, typer.Option(help="Passes over the training frames (detector).")
        ] = 16,
        work_dir: Annotated[
            Path, typer.Option(help="Folder for rendered frames and per-epoch checkpoints.")
        ] = DEFAULT_WORK_DIR,
        resume: Annotated[
            bool, typer.Option(help="Carry on from the checkpoints in --work-dir (same settings).")
        ] = False,
    ) -> None:
        """Render Layout-A scenes (no Exp-3 distractors, training seeds), train, validate, save."""
        from services.config import validate
        from training.lite.train import TrainLiteConfig, run

        config = validate(
            TrainLiteConfig,
            {
                "frames": frames,
                "seed": seed,
                "out": out,
                "detector_out": detector_out,
                "epochs": epochs,
                "detector_epochs": detector_epochs,
                "work_dir": work_dir,
                "resume": resume,
            },
            "train-lite options",
        )
        run(config)
