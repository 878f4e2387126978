"""``sgnav models train-lite``: train the lite backend's crop model on simulator renders."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS, DEFAULT_WEIGHTS


def register(app: typer.Typer) -> None:
    """Add ``train-lite`` to the ``models`` group."""

    @app.command("train-lite")
    def train_lite(
        frames: Annotated[int, typer.Option(help="Rendered training frames (validation adds 20 %).")] = 1800,
        seed: Annotated[int, typer.Option(help="Seed of scenes, poses, crops and training.")] = 0,
        out: Annotated[Path, typer.Option(help="Weights file to write (atomically).")] = DEFAULT_WEIGHTS,
        epochs: Annotated[int, typer.Option(help="Passes over the training crops.")] = 18,
    ) -> None:
        """Render harbour scenes, train the crop classifier, print validation accuracy, save weights."""
        from services.config import validate
        from training.lite.train import TrainLiteConfig, run

        config = validate(
            TrainLiteConfig,
            {"frames": frames, "seed": seed, "out": out, "epochs": epochs},
            "train-lite options",
        )
        run(config)

    @app.command("train-detector")
    def train_detector(
        frames: Annotated[int, typer.Option(help="Rendered training frames (validation adds 15 %).")] = 2400,
        seed: Annotated[int, typer.Option(help="Seed of scenes, poses, augmentation and training.")] = 0,
        out: Annotated[
            Path, typer.Option(help="Weights file to write (atomically).")
        ] = DEFAULT_DETECTOR_WEIGHTS,
        epochs: Annotated[int, typer.Option(help="Passes over the training frames.")] = 16,
    ) -> None:
        """Render harbour scenes, train the instance detector, print validation recall, save weights."""
        from services.config import validate
        from training.lite.detector_train import TrainDetectorConfig, run

        config = validate(
            TrainDetectorConfig,
            {"frames": frames, "seed": seed, "out": out, "epochs": epochs},
            "train-detector options",
        )
        run(config)
