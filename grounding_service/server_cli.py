"""``sgnav serve``: the grounding HTTP server (with ``--zenoh``, also the grounding stream, same process)."""

from __future__ import annotations

import os
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

#: The one environment variable SGNav reads (issue 4): the bearer token, read once here.
TOKEN_ENV = "SGNAV_API_TOKEN"


class Backend(StrEnum):
    lite = "lite"
    hf = "hf"


def build_server_config(
    config_file: Path | None = None,
    host: str | None = None,
    port: int | None = None,
    backend: str | None = None,
    workers: int | None = None,
    max_concurrency: int | None = None,
    max_queue: int | None = None,
    token: str | None = None,
    zenoh: bool | None = None,
    listen: str | None = None,
    connect: str | None = None,
    instance: str | None = None,
    log_level: str | None = None,
    public_docs: bool | None = None,
    ros2: bool | None = None,
) -> Any:
    """A validated ``ServerConfig``: the file's values (or defaults) with the given flags on top.

    Giving ``listen``, ``connect`` or ``ros2`` without ``zenoh`` turns the stream on.
    """
    from grounding_service.server.settings import ServerConfig, load_server_config
    from services.bus import parse_endpoints
    from services.config import validate

    data = load_server_config(config_file).model_dump()
    overrides = {
        "host": host,
        "port": port,
        "workers": workers,
        "zenoh": zenoh,
        "log_level": log_level,
        "public_docs": public_docs,
    }
    data.update({key: value for key, value in overrides.items() if value is not None})
    if backend is not None:
        data["grounding"]["backend"] = backend
    if max_concurrency is not None:
        data["concurrency"]["max_concurrency"] = max_concurrency
    if max_queue is not None:
        data["concurrency"]["max_queue"] = max_queue
    if token is not None:
        data["token"] = token
    if listen is not None:
        data["stream"]["bus"]["listen"] = parse_endpoints(listen)
    if connect is not None:
        data["stream"]["bus"]["connect"] = parse_endpoints(connect)
    if instance is not None:
        data["stream"]["instance"] = instance
    if ros2 is not None:
        data["stream"]["ros2"] = ros2
    if zenoh is None and (listen or connect or ros2):
        data["zenoh"] = True  # bus endpoints only make sense with the stream on
    return validate(ServerConfig, data, "sgnav serve")


def resolve_token(token_file: Path | None) -> str | None:
    """The bearer token: ``--token-file`` wins, else ``SGNAV_API_TOKEN``, else None (no auth)."""
    from grounding_service.server.settings import read_token_file

    if token_file is not None:
        return read_token_file(token_file)
    return os.environ.get(TOKEN_ENV) or None


def register(app: typer.Typer) -> None:
    """Add ``serve`` to the top-level CLI."""

    @app.command("serve")
    def serve(
        host: Annotated[
            str | None, typer.Option(help="Address to bind [default: 127.0.0.1, loopback only]")
        ] = None,
        port: Annotated[int | None, typer.Option(help="TCP port [default: 8000]")] = None,
        backend: Annotated[Backend | None, typer.Option(help="Grounding backend [default: lite]")] = None,
        workers: Annotated[
            int | None, typer.Option(help="Server processes, each loading the models once")
        ] = None,
        config: Annotated[
            Path | None, typer.Option("--config", help="ServerConfig or GroundingConfig YAML; flags win")
        ] = None,
        max_concurrency: Annotated[int | None, typer.Option(help="Model calls at once per process")] = None,
        max_queue: Annotated[
            int | None, typer.Option(help="Requests waiting for a model slot before 503")
        ] = None,
        token_file: Annotated[
            Path | None,
            typer.Option(help=f"File holding the bearer token (else ${TOKEN_ENV}; none: no auth)"),
        ] = None,
        zenoh: Annotated[
            bool | None, typer.Option("--zenoh/--no-zenoh", help="Also run the Zenoh grounding stream")
        ] = None,
        listen: Annotated[
            str | None, typer.Option(help="Zenoh endpoints to listen on, comma-separated")
        ] = None,
        connect: Annotated[
            str | None, typer.Option(help="Zenoh endpoints to connect to, comma-separated")
        ] = None,
        instance: Annotated[
            str | None, typer.Option(help="Liveliness instance name [default: grounding0]")
        ] = None,
        log_level: Annotated[str | None, typer.Option(help="critical|error|warning|info|debug")] = None,
        public_docs: Annotated[
            bool | None,
            typer.Option(
                "--public-docs/--private-docs",
                help="/docs, /redoc, /openapi.json without the token (default) or behind it",
            ),
        ] = None,
        ros2: Annotated[
            bool | None,
            typer.Option(
                "--ros2/--no-ros2",
                help="With the stream, also serve ROS 2 vehicles: CDR on the zenoh-bridge-ros2dds keys",
            ),
        ] = None,
    ) -> None:
        """Serve POST /ground (frame + description -> box and z_t), /readyz, /metrics; OpenAPI at /docs."""
        from grounding_service.server.runner import run_server

        server_config = build_server_config(
            config,
            host,
            port,
            backend.value if backend else None,
            workers,
            max_concurrency,
            max_queue,
            resolve_token(token_file),
            zenoh,
            listen,
            connect,
            instance,
            log_level,
            public_docs,
            ros2,
        )
        run_server(server_config)
