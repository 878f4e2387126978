"""``sgnav control run`` (heavy imports happen inside the command).

Option defaults are :class:`ControlConfig`'s (the bus: ``BusConfig``'s, or a ``--bus-config`` file), and
the config checks live on those models; this module only maps options onto them.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from control_client.config import ControlConfig

#: ``ControlConfig``'s field defaults: the options' defaults.
DEFAULTS = {name: field.default for name, field in ControlConfig.model_fields.items()}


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
    vehicle: Annotated[str, typer.Option(help="Vehicle id on the bus")] = DEFAULTS["vehicle"],
    grounding: Annotated[str, typer.Option(help="'inproc' or the grounding server URL")] = DEFAULTS[
        "grounding"
    ],
    rate_hz: Annotated[float, typer.Option(help="Control rate (Hz)")] = DEFAULTS["rate_hz"],
    refresh_every: Annotated[
        int, typer.Option(min=1, help="Control steps between grounding requests")
    ] = DEFAULTS["refresh_every"],
    safe_stop_after_s: Annotated[
        float, typer.Option(help="Seconds without a valid target before a safe stop")
    ] = DEFAULTS["safe_stop_after_s"],
    method: Annotated[str, typer.Option(help="sgnav | no_target | vision_only")] = DEFAULTS["method"],
    seed: Annotated[int, typer.Option(min=0, help="Policy seed (which checkpoint)")] = DEFAULTS["seed"],
    checkpoint_dir: Annotated[
        Path | None, typer.Option(help="Directory of {method}_seed{seed}.zip")
    ] = DEFAULTS["checkpoint_dir"],
    policy_protocol: Annotated[
        str,
        typer.Option(help="Without --checkpoint-dir: the shipped set trained on paper or randomised scenes"),
    ] = DEFAULTS["policy_protocol"],
    lockstep: Annotated[
        bool, typer.Option(help="One command per simulator state (deterministic episodes)")
    ] = DEFAULTS["lockstep"],
    grounding_timeout_s: Annotated[float, typer.Option(help="Per-request grounding timeout (s)")] = DEFAULTS[
        "grounding_timeout_s"
    ],
    max_steps: Annotated[int | None, typer.Option(min=1, help="Stop after this many commands")] = DEFAULTS[
        "max_steps"
    ],
    listen: Annotated[str | None, typer.Option(help="Zenoh endpoints to listen on, comma-separated")] = None,
    connect: Annotated[
        str | None, typer.Option(help="Zenoh endpoints to connect to, comma-separated")
    ] = None,
    mode: Annotated[str | None, typer.Option(help="Zenoh mode: peer | client (default: peer)")] = None,
    bus_config: Annotated[
        Path | None,
        typer.Option(
            help="YAML of the bus settings (BusConfig: tls, user, password_file...); flags override"
        ),
    ] = None,
    ros2: Annotated[
        bool, typer.Option("--ros2", help="Drive a ROS 2 vehicle: its Image, Odometry in, Twist out (CDR)")
    ] = False,
    record: Annotated[
        Path | None,
        typer.Option(
            help="Record the run to this MCAP file (ROS 2 profile: camera, odometry, cmd_vel, grounding, "
            "events; open it in Foxglove)"
        ),
    ] = DEFAULTS["record"],
) -> None:
    """Drive a vehicle: camera and state from Zenoh in, commands out."""
    from control_client.client import run_control
    from services.bus import bus_config_from
    from services.config import validate

    bus = bus_config_from(bus_config, "control run --bus-config", mode=mode, listen=listen, connect=connect)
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
            "policy_protocol": policy_protocol,
            "lockstep": lockstep,
            "grounding_timeout_s": grounding_timeout_s,
            "max_steps": max_steps,
            "bus": bus,
            "record": record,
        },
        "control run",
    )
    setup_logging()
    import threading

    from control_client.ros2_vehicle import o_env_from_odometry
    from services.ros2_bridge import control_bridge, started_when

    bridge = control_bridge(cfg.bus, cfg.vehicle, o_env_from_odometry) if ros2 else None
    ready = threading.Event()
    ready.set()
    with started_when(bridge, ready):
        stats = run_control(cfg)
    typer.echo(
        f"control: {stats['commands']} commands, {stats['grounded']} grounded frames, "
        f"{stats['grounding_errors']} grounding errors, {stats['safe_stops']} safe stops"
    )


def register(app: typer.Typer) -> None:
    """Add the ``control`` group to the top-level app."""
    app.add_typer(control_app, name="control")
