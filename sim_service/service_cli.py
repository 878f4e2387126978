"""``sgnav sim run``: the simulator service on the Zenoh bus (light module; zenoh imported in the command)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from typer import Option as Opt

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
        vehicle: Annotated[str | None, Opt(help="Vehicle id in the keys (default: asv0)")] = None,
        task: Annotated[int | None, Opt(help="Task 1, 2 or 3 (default: 1)")] = None,
        layout: Annotated[str | None, Opt(help="Layout A, B, C or D (default: A)")] = None,
        distractors: Annotated[
            str | None, Opt(help="none, colour, shape, semantic or all (default: none)")
        ] = None,
        seed: Annotated[int | None, Opt(help="Seed of the first episode (default: 0)")] = None,
        protocol: Annotated[
            str | None,
            Opt(help="Scene protocol: paper (the paper's placements) or randomised (default: paper)"),
        ] = None,
        mode: Annotated[
            str | None, Opt(help="realtime (wall clock) or lockstep (a step per command) (default: realtime)")
        ] = None,
        rate_hz: Annotated[float | None, Opt(help="Realtime step rate, Hz (default: 10)")] = None,
        camera_width: Annotated[int | None, Opt(help="Frame width, px (default: 640)")] = None,
        camera_height: Annotated[int | None, Opt(help="Frame height, px (default: 480)")] = None,
        encoding: Annotated[str | None, Opt(help="Frame encoding rgb8 or jpeg (default: rgb8)")] = None,
        listen: Annotated[
            str | None, Opt(help="Comma-separated endpoints to listen on (default: tcp/127.0.0.1:7447)")
        ] = None,
        connect: Annotated[str | None, Opt(help="Comma-separated endpoints to connect to")] = None,
        episodes: Annotated[int | None, Opt(help="Exit after this many episodes (default: run on)")] = None,
        ros2: Annotated[
            bool,
            Opt("--ros2", help="Also publish ROS 2 messages (CDR, zenoh-bridge-ros2dds keys), take Twist"),
        ] = False,
        config: Annotated[
            Path | None, Opt("--config", help="YAML file of SimServiceConfig; flags override it")
        ] = None,
    ) -> None:
        """Run the simulator as a service: frames, state and episode events out, commands in."""
        import logging

        from rich.console import Console

        from services.bus import parse_endpoints
        from sim_service.service import SimService

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
        overrides: dict[str, Any] = {
            "vehicle": vehicle,
            "task": task,
            "layout": layout,
            "distractors": distractors,
            "seed": seed,
            "protocol": protocol,
            "mode": mode,
            "rate_hz": rate_hz,
            "camera_width": camera_width,
            "camera_height": camera_height,
            "encoding": encoding,
            "episodes": episodes,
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
            f"protocol {cfg.protocol}, seed {cfg.seed}, {cfg.mode}, "
            f"{cfg.camera_width}x{cfg.camera_height} {cfg.encoding}, "
            f"listen {cfg.bus.listen or '-'}, connect {cfg.bus.connect or '-'}"
        )
        from services.ros2_bridge import simulator_bridge, started_when

        bridge = simulator_bridge(cfg.bus, cfg.vehicle) if ros2 else None
        with started_when(bridge, service.ready):
            stats = service.run()
        console.print(
            f"sim {cfg.vehicle} stopped: {stats.steps} steps, {stats.episodes} episodes, "
            f"{stats.commands} commands ({stats.invalid_commands} invalid, "
            f"{stats.out_of_sequence_commands} out of sequence), {stats.resets} resets"
        )
