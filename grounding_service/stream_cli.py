"""``sgnav ground stream``: ground every vehicle's camera frames from the Zenoh bus, publish z_t back."""

from __future__ import annotations

import threading
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from services.signals import stop_on_signals

#: Seconds between two refreshes of the status line.
STATUS_PERIOD_S = 1.0


class Backend(StrEnum):
    lite = "lite"
    hf = "hf"


def build_stream_config(
    config_file: Path | None = None,
    listen: str | None = None,
    connect: str | None = None,
    backend: str | None = None,
    instance: str | None = None,
    workers: int | None = None,
) -> Any:
    """A validated ``ServerConfig`` (its ``grounding`` and ``stream`` parts are used) with flags on top.

    With neither ``listen`` nor ``connect`` anywhere, the stream connects to ``tcp/127.0.0.1:7447``.
    """
    from grounding_service.server.settings import ServerConfig
    from grounding_service.server_cli import build_server_config
    from services.bus import DEFAULT_ENDPOINT
    from services.config import validate

    config = build_server_config(
        config_file, backend=backend, listen=listen, connect=connect, instance=instance
    )
    data = config.model_dump()
    if workers is not None:
        data["stream"]["workers"] = workers
    if not data["stream"]["bus"]["listen"] and not data["stream"]["bus"]["connect"]:
        data["stream"]["bus"]["connect"] = [DEFAULT_ENDPOINT]  # a router or simulator peer on loopback
    return validate(ServerConfig, data, "sgnav ground stream")


def run(
    config: Any, stop: threading.Event | None = None, show_status: bool = True, ros2: bool = False
) -> Any:
    """Load the backend once, run the stream until ``stop`` is set (or Ctrl-C / SIGTERM); returns its stats.

    Args:
        config: a ``ServerConfig``; its ``grounding`` and ``stream`` parts are used.
        stop: set it to end the stream (the CLI sets it on SIGINT/SIGTERM).
        show_status: show a live status line (frames received, grounded, superseded).
        ros2: also answer ROS 2 vehicles on the zenoh-bridge-ros2dds keys (``services.ros2_bridge``).
    """
    from rich.console import Console

    from grounding_service.pipeline import Grounder
    from grounding_service.stream import GroundingStream

    stop = stop or threading.Event()
    console = Console(stderr=True)
    with console.status(f"loading the {config.grounding.backend} backend..."):
        grounder = Grounder(config.grounding)
        grounder.warmup()
    import contextlib

    from services.ros2_bridge import grounding_bridge

    with (
        GroundingStream(config.stream, grounder) as stream,
        grounding_bridge(config.stream.bus) if ros2 or config.stream.ros2 else contextlib.nullcontext(),
    ):
        console.print(
            f"grounding stream [bold]{config.stream.instance}[/] up "
            f"(listen={config.stream.bus.listen} connect={config.stream.bus.connect}); Ctrl-C stops it"
        )
        if not show_status:
            stop.wait()
            return stream.stats
        with console.status("") as status:
            while not stop.wait(STATUS_PERIOD_S):
                s = stream.stats
                problem = stream.health_problem()
                status.update(
                    f"frames received {s.frames_received}, grounded {s.frames_grounded}, superseded "
                    f"{s.frames_superseded}, dropped {s.frames_dropped}, no description "
                    f"{s.frames_without_description}, errors {s.errors}, worker restarts {s.worker_restarts}"
                    + (f" [red]NOT GROUNDING: {problem}[/]" if problem else "")
                )
    return stream.stats


def register(app: typer.Typer) -> None:
    """Add ``stream`` to the ``ground`` group."""

    @app.command("stream")
    def stream(
        listen: Annotated[
            str | None, typer.Option(help="Zenoh endpoints to listen on, comma-separated")
        ] = None,
        connect: Annotated[
            str | None, typer.Option(help="Zenoh endpoints to connect to [default: tcp/127.0.0.1:7447]")
        ] = None,
        backend: Annotated[Backend | None, typer.Option(help="Grounding backend [default: lite]")] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="ServerConfig or GroundingConfig YAML")
        ] = None,
        instance: Annotated[
            str | None, typer.Option(help="Liveliness instance name [default: grounding0]")
        ] = None,
        workers: Annotated[
            int | None, typer.Option(help="Threads grounding frames (one vehicle each)")
        ] = None,
        ros2: Annotated[
            bool,
            typer.Option("--ros2", help="Also serve ROS 2 vehicles: CDR on the zenoh-bridge-ros2dds keys"),
        ] = False,
    ) -> None:
        """Ground vehicles' camera frames from the bus; publish box and z_t on sgnav/<v>/grounding/target."""
        stream_config = build_stream_config(
            config, listen, connect, backend.value if backend else None, instance, workers
        )
        with stop_on_signals(threading.Event()) as stop:
            run(stream_config, stop, ros2=ros2)
