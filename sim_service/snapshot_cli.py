"""``sgnav sim snapshot`` and ``sgnav sim contact-sheet``: what the ASV's camera sees."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``snapshot`` and ``contact-sheet`` to the ``sim`` group."""

    @app.command()
    def snapshot(
        out: Annotated[Path, typer.Option("--out", help="Folder for frame.png and truth.json.")],
        task: Annotated[
            int,
            typer.Option(
                "--task", help="1 magenta floating marker, 2 large green buoy, 3 yellow patrol boat."
            ),
        ] = 1,
        layout: Annotated[str, typer.Option("--layout", help="A (training) or B, C, D.")] = "A",
        distractors: Annotated[
            str, typer.Option("--distractors", help="none, colour, shape, semantic or all.")
        ] = "none",
        seed: Annotated[int, typer.Option("--seed", help="Episode seed.")] = 0,
        protocol: Annotated[
            str,
            typer.Option(
                "--protocol",
                help="paper (the paper's placements) or randomised (placements, start, traffic, "
                "wind and current drawn from the seed; the frame is the start pose as drawn).",
            ),
        ] = "paper",
        range_m: Annotated[
            float | None,
            typer.Option("--range", help="Place the ASV this many metres from the target, facing it."),
        ] = None,
        width: Annotated[int, typer.Option("--width", help="Frame width, pixels.")] = 640,
        height: Annotated[int, typer.Option("--height", help="Frame height, pixels.")] = 480,
        world_dir: Annotated[
            Path | None,
            typer.Option("--world-dir", help="Folder of edited scene files (a copy of sim_service/data)."),
        ] = None,
    ) -> None:
        """Render one camera frame and write DIR/frame.png and DIR/truth.json (ground truth)."""
        from services.config import validate
        from sim_service.snapshot import SnapshotConfig, run

        config = validate(
            SnapshotConfig,
            {
                "task": task,
                "layout": layout,
                "distractors": distractors,
                "seed": seed,
                "protocol": protocol,
                "range_m": range_m,
                "out": out,
                "world_dir": world_dir,
                "camera": {"width": width, "height": height},
            },
            "sgnav sim snapshot",
        )
        truth = run(config)
        target = truth.target()
        seen = f"box {target.box} visible {target.visible_fraction:.2f}" if target.box else "out of view"
        typer.echo(
            f"wrote {out / 'frame.png'} and {out / 'truth.json'}: target {target.id} "
            f"{seen} at {target.distance_m:.1f} m"
        )

    @app.command("contact-sheet")
    def contact_sheet(
        out: Annotated[Path, typer.Option("--out", help="PNG file to write.")] = Path(
            "docs/images/contact_sheet.png"
        ),
        seed: Annotated[int, typer.Option("--seed", help="Episode seed of every frame.")] = 0,
        tile_width: Annotated[int, typer.Option("--tile-width", help="Width of one frame, pixels.")] = 320,
    ) -> None:
        """A labelled grid of camera frames over tasks, layouts and distractor sets."""
        from services.config import validate
        from sim_service.contact_sheet import ContactSheetConfig, run

        config = validate(
            ContactSheetConfig,
            {"out": out, "seed": seed, "tile_width": tile_width},
            "sgnav sim contact-sheet",
        )
        path = run(config)
        typer.echo(f"wrote {path}")
