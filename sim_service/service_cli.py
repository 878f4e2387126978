"""``sgnav sim run``: the simulator service on the Zenoh bus (light module; zenoh imported in the command)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from services.config import load_file, validate


def build_config(config_file: Path | None, overrides: dict[str, Any]) -> Any:
    """The service config: ``config_file`` (YAML, optional) with the flags given on the command line on top.

    Raises:
        ConfigError: the file or a flag is invalid (the message names the field).
    """
    from sim_service.service import SimServiceConfig

    base = load_file(SimServiceConfig, config_file).model_dump(mode="json") if config_file else {}
    bus_flags = {key: overrides.pop(key, None) for key in ("listen", "connect")}
    merged = {**base, **{k: v for k, v in overrides.items() if v is not None}}
    bus = dict(base.get("bus") or SimServiceConfig().bus.model_dump(mode="json"))
    bus.update({k: v for k, v in bus_flags.items() if v is not None})
    merged["bus"] = bus
    return validate(SimServiceConfig, merged, "sgnav sim run")


def register(app: typer.Typer) -> None:
    """Add ``run`` to the ``sim`` group."""

    @app.command("run")
    def run_command(
        vehicle: Annotated[str | None, typer.Option(help="Vehicle id in the key expressions [asv0]")] = None,
        task: Annotated[int | None, typer.Option(help="Task 1, 2 or 3 [1]")] = None,
        layout: Annotated[str | None, typer.Option(help="Layout A, B, C or D [A]")] = None,
        distractors: Annotated[
            str | None, typer.Option(help="none, colour, shape, semantic or all [none]")
        ] = None,
        seed: Annotated[int | None, typer.Option(help="Seed of the first episode [0]")] = None,
        mode: Annotated[
            str | None,
            typer.Option(help="realtime (wall clock) or lockstep (one step per command) [realtime]"),
        ] = None,
        rate_hz: Annotated[float | None, typer.Option(help="Realtime step rate, Hz [10]")] = None,
        camera_width: Annotated[int | None, typer.Option(help="Frame width, px [640]")] = None,
        camera_height: Annotated[int | None, typer.Option(help="Frame height, px [480]")] = None,
        encoding: Annotated[str | None, typer.Option(help="Frame encoding rgb8 or jpeg [rgb8]")] = None,
        listen: Annotated[
            str | None, typer.Option(help="Comma-separated Zenoh endpoints to listen on [tcp/127.0.0.1:7447]")
        ] = None,
        connect: Annotated[
            str | None, typer.Option(help="Comma-separated Zenoh endpoints to connect to")
        ] = None,
        episodes: Annotated[int | None, typer.Option(help="Exit after this many episodes [run on]")] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="YAML file of SimServiceConfig; flags override it")
        ] = None,
    ) -> None:
        """Run the simulator as a service: frames, state and episode events out, commands in."""
        import logging

        from rich.console import Console

        from services.bus import parse_endpoints
        from sim_service.service import SimService

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
        overrides: dict[str, Any] = {
            "vehicle": vehicle, "task": task, "layout": layout, "distractors": distractors, "seed": seed,
            "mode": mode, "rate_hz": rate_hz, "camera_width": camera_width, "camera_height": camera_height,
            "encoding": encoding, "episodes": episodes,
            "listen": parse_endpoints(listen) if listen is not None else None,
            "connect": parse_endpoints(connect) if connect is not None else None,
        }
        if connect is not None and listen is None:
            overrides["listen"] = []  # connecting to a router: do not also claim the default port
        cfg = build_config(config, overrides)
        service = SimService(cfg)  # validates the scene before anything is printed or opened
        console = Console(stderr=True, soft_wrap=True)
        console.print(
            f"sim {cfg.vehicle}: task {cfg.task}, layout {cfg.layout}, distractors {cfg.distractors}, "
            f"seed {cfg.seed}, {cfg.mode}, {cfg.camera_width}x{cfg.camera_height} {cfg.encoding}, "
            f"listen {cfg.bus.listen or '-'}, connect {cfg.bus.connect or '-'}"
        )
        stats = service.run()
        console.print(
            f"sim {cfg.vehicle} stopped: {stats.steps} steps, {stats.episodes} episodes, "
            f"{stats.commands} commands ({stats.invalid_commands} invalid, "
            f"{stats.out_of_sequence_commands} out of sequence), {stats.resets} resets"
        )
