"""``sgnav models train-lite`` and ``train-detector``: train the lite backend's networks on simulator renders.

Options left out take the training config's defaults (``TrainLiteConfig``, ``TrainDetectorConfig``),
their one home; the help names them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from grounding_service.lite.config import DEFAULT_DETECTOR_WEIGHTS, DEFAULT_WEIGHTS


def _train(config_class: type, run: Callable[[Any], Any], given: dict[str, Any], command: str) -> None:
    """Validate the options given (the rest default in ``config_class``) and run the training."""
    from services.config import validate

    options = {key: value for key, value in given.items() if value is not None}
    run(validate(config_class, options, f"{command} options"))


def register(app: typer.Typer) -> None:
    """Add ``train-lite`` and ``train-detector`` to the ``models`` group."""

    @app.command("train-lite")
    def train_lite(
        frames: Annotated[
            int | None, typer.Option(help="Rendered training frames (default 1800; validation adds 20 %).")
        ] = None,
        seed: Annotated[
            int | None, typer.Option(help="Seed of scenes, poses, crops and training (default 0).")
        ] = None,
        out: Annotated[Path, typer.Option(help="Weights file to write (atomically).")] = DEFAULT_WEIGHTS,
        epochs: Annotated[
            int | None, typer.Option(help="Passes over the training crops (default 18).")
        ] = None,
        cast_jitter: Annotated[
            float | None,
            typer.Option(help="White-balance augmentation: channel gains 1 +- this (default 0.12)."),
        ] = None,
    ) -> None:
        """Render harbour scenes, train the crop classifier, print validation accuracy, save weights."""
        from training.lite.train import TrainLiteConfig, run

        given = {"frames": frames, "seed": seed, "out": out, "epochs": epochs, "cast_jitter": cast_jitter}
        _train(TrainLiteConfig, run, given, "train-lite")

    @app.command("train-detector")
    def train_detector(
        frames: Annotated[
            int | None, typer.Option(help="Rendered training frames (default 2400; validation adds 15 %).")
        ] = None,
        seed: Annotated[
            int | None, typer.Option(help="Seed of scenes, poses, augmentation and training (default 0).")
        ] = None,
        out: Annotated[
            Path, typer.Option(help="Weights file to write (atomically).")
        ] = DEFAULT_DETECTOR_WEIGHTS,
        epochs: Annotated[
            int | None, typer.Option(help="Passes over the training frames (default 16).")
        ] = None,
        fov_range: Annotated[
            tuple[float, float] | None,
            typer.Option(
                help="Fields of view (deg, LOW HIGH) the 320x240 half of the frames is rendered at "
                "(default 55 115)."
            ),
        ] = None,
        fixed_fov: Annotated[
            bool, typer.Option(help="Render every frame at the onboard camera's field of view instead.")
        ] = False,
    ) -> None:
        """Render harbour scenes, train the instance detector, print validation recall, save weights."""
        from training.lite.detector_train import TrainDetectorConfig, run

        if fixed_fov and fov_range is not None:
            raise typer.BadParameter("give --fov-range or --fixed-fov, not both")
        # None means "not given" to _train; a fixed field of view is an explicit empty range.
        fov_range_deg = () if fixed_fov else fov_range
        given = {"frames": frames, "seed": seed, "out": out, "epochs": epochs, "fov_range_deg": fov_range_deg}
        _train(TrainDetectorConfig, run, given, "train-detector")
