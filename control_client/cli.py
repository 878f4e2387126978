"""``sgnav control run`` (heavy imports happen inside the command)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from services.errors import ConfigError


def setup_logging() -> None:
    from rich.console import Console
    from rich.logging import RichHandler

    logging.basicConfig(
        level=logging.INFO,
        format="%(message)s",
        handlers=[RichHandler(console=Console(stderr=True), show_path=False)],
        force=True,
    )
    # httpx logs every request at INFO: one line per grounding call would drown the client's own log.
    logging.getLogger("httpx").setLevel(logging.WARNING)


control_app = typer.Typer(
    help="The runtime control client: policy at control rate, grounding asynchronously.", no_args_is_help=True
)


@control_app.command("run")
def control_run(
    description: Annotated[str, typer.Option(help="The operator's target description")],
    vehicle: Annotated[str, typer.Option(help="Vehicle id on the bus")] = "asv0",
    grounding: Annotated[str, typer.Option(help="'inproc' or the grounding server URL")] = "inproc",
    rate_hz: Annotated[float, typer.Option(help="Control rate (Hz)")] = 10.0,
    refresh_every: Annotated[int, typer.Option(min=1, help="Control steps between grounding requests")] = 5,
    safe_stop_after_s: Annotated[
        float, typer.Option(help="Seconds without a valid target before a safe stop")
    ] = 3.0,
    method: Annotated[str, typer.Option(help="sgnav | no_target | vision_only")] = "sgnav",
    seed: Annotated[int, typer.Option(min=0, help="Policy seed (which checkpoint)")] = 0,
    checkpoint_dir: Annotated[Path | None, typer.Option(help="Directory of {method}_seed{seed}.zip")] = None,
    lockstep: Annotated[
        bool, typer.Option(help="One command per simulator state (deterministic episodes)")
    ] = False,
    grounding_timeout_s: Annotated[float, typer.Option(help="Per-request grounding timeout (s)")] = 2.0,
    max_steps: Annotated[int | None, typer.Option(min=1, help="Stop after this many commands")] = None,
    listen: Annotated[str | None, typer.Option(help="Zenoh endpoints to listen on, comma-separated")] = None,
    connect: Annotated[
        str | None, typer.Option(help="Zenoh endpoints to connect to, comma-separated")
    ] = None,
    mode: Annotated[str, typer.Option(help="Zenoh mode: peer | client")] = "peer",
) -> None:
    """Drive a vehicle: camera and state from Zenoh in, commands out."""
    from control_client.client import ControlConfig, run_control
    from services.bus import BusConfig, parse_endpoints
    from services.config import validate

    if method == "oracle":
        raise ConfigError(
            "method 'oracle' needs simulator ground truth, which the control client never has: "
            "use sgnav, no_target or vision_only"
        )
    bus = {"mode": mode, "listen": parse_endpoints(listen), "connect": parse_endpoints(connect)}
    cfg = validate(
        ControlConfig,
        {
            "description": description,
            "vehicle": vehicle,
            "grounding": grounding,
            "rate_hz": rate_hz,
            "refresh_every": refresh_every,
            "safe_stop_after_s": safe_stop_after_s,
            "method": method,
            "seed": seed,
            "checkpoint_dir": checkpoint_dir,
            "lockstep": lockstep,
            "grounding_timeout_s": grounding_timeout_s,
            "max_steps": max_steps,
            "bus": validate(BusConfig, bus, "bus"),
        },
        "control run",
    )
    if not (grounding == "inproc" or grounding.startswith(("http://", "https://"))):
        raise ConfigError(
            f"--grounding {grounding!r} is invalid: use 'inproc' or a URL such as http://127.0.0.1:8000"
        )
    setup_logging()
    stats = run_control(cfg)
    typer.echo(
        f"control: {stats['commands']} commands, {stats['grounded']} grounded frames, "
        f"{stats['grounding_errors']} grounding errors, {stats['safe_stops']} safe stops"
    )


def register(app: typer.Typer) -> None:
    """Add the ``control`` group to the top-level app."""
    app.add_typer(control_app, name="control")
