"""``sgnav view``: relay a running loop from the Zenoh bus to Foxglove (light module)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from typer import Option as Opt


def register(app: typer.Typer) -> None:
    """Add ``view`` at the top level."""

    @app.command("view")
    def view_command(
        connect: Annotated[
            str | None,
            Opt(help="Comma-separated Zenoh endpoints to connect to (default: tcp/127.0.0.1:7447)"),
        ] = None,
        vehicle: Annotated[str, Opt(help="Vehicle id whose keys are relayed")] = "asv0",
        port: Annotated[int, Opt(min=0, max=65535, help="Foxglove WebSocket port (0: any free port)")] = 8765,
        host: Annotated[str, Opt(help="Address the Foxglove server binds")] = "127.0.0.1",
        record: Annotated[Path | None, Opt(help="Also record what is relayed to this MCAP file")] = None,
        bus_config: Annotated[
            Path | None, Opt(help="YAML of the bus settings (BusConfig: tls, user, password_file...)")
        ] = None,
    ) -> None:
        """Serve a running loop live to Foxglove: camera with grounded boxes, odometry, commands, z_t, map.

        In Foxglove: Open connection -> Foxglove WebSocket -> ws://HOST:PORT.
        """
        import logging
        import threading

        from rich.console import Console

        from services.bus import DEFAULT_ENDPOINT, bus_config_from
        from services.config import validate
        from services.signals import stop_on_signals
        from sgnav.view import LiveView, ViewConfig

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
        bus = bus_config_from(
            bus_config,
            "sgnav view --bus-config",
            connect=connect,
            defaults={"connect": [DEFAULT_ENDPOINT], "connect_timeout_ms": -1},
        )
        endpoints = bus.connect
        config = validate(
            ViewConfig,
            {
                "vehicle": vehicle,
                "host": host,
                "port": port,
                "record": record,
                "bus": bus.model_dump(),
            },
            "sgnav view",
        )
        console = Console(stderr=True, soft_wrap=True)
        view = LiveView(config)
        with view:
            console.print(
                f"view {config.vehicle}: bus {', '.join(endpoints) or '-'} -> "
                f"Foxglove ws://{config.host}:{view.port} (Ctrl-C stops)"
            )
            with stop_on_signals(threading.Event()) as stop:
                while not stop.wait(0.2):
                    pass
        console.print(f"view {config.vehicle} stopped: relayed {sum(view.relayed.values())} messages")
        if record is not None:
            console.print(f"recorded {record}")
