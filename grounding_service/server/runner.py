"""Running the app under uvicorn: one process, or ``workers`` processes sharing one listening socket."""

from __future__ import annotations

import copy
import functools
import json
import logging
from typing import Any

from grounding_service.server.service import GrounderFactory, default_grounder
from grounding_service.server.settings import ServerConfig
from services.errors import ServiceUnavailableError

log = logging.getLogger("sgnav.server")


def log_config(level: str) -> dict[str, Any]:
    """uvicorn's logging configuration, extended to the ``sgnav`` loggers (workers apply it too)."""
    from uvicorn.config import LOGGING_CONFIG

    config = copy.deepcopy(LOGGING_CONFIG)
    config["loggers"]["sgnav"] = {"handlers": ["default"], "level": level.upper(), "propagate": False}
    return config


def uvicorn_settings(config: ServerConfig) -> dict[str, Any]:
    """uvicorn's connection limits and deadlines for ``config.http`` (the app adds the body deadline)."""
    from grounding_service.server.protocol import GuardedHttpToolsProtocol

    http = config.http
    return {
        "http": functools.partial(
            GuardedHttpToolsProtocol,
            header_timeout_s=http.header_timeout_s,
            max_header_bytes=http.max_header_bytes,
        ),
        "timeout_keep_alive": http.keep_alive_timeout_s,
        "limit_concurrency": http.max_connections,
    }


def config_json(config: ServerConfig) -> str:
    """``config`` as JSON with the token in clear: handed to worker processes over a pipe, never written."""
    data = config.model_dump(mode="json")
    data["token"] = config.token.get_secret_value() if config.token is not None else None
    return json.dumps(data)


def run_server(config: ServerConfig, grounder_factory: GrounderFactory = default_grounder) -> None:
    """Serve until interrupted (Ctrl-C / SIGTERM shut down gracefully, closing any Zenoh session).

    Raises:
        ServiceUnavailableError: the port could not be bound or the backend failed to load.
    """
    import uvicorn

    common: dict[str, Any] = {
        "host": config.host,
        "port": config.port,
        "log_config": log_config(config.log_level),
        "log_level": config.log_level,
        "access_log": config.log_level == "debug",
        "lifespan": "on",
        "timeout_graceful_shutdown": 5,
        **uvicorn_settings(config),
    }
    if config.workers > 1:
        from uvicorn.supervisors import Multiprocess

        from grounding_service.server.app import create_app_from_json
        from grounding_service.server.metrics import multiprocess_folder

        factory = functools.partial(create_app_from_json, config_json(config), grounder_factory)
        uvicorn_config = uvicorn.Config(factory, factory=True, workers=config.workers, **common)
        socket = uvicorn_config.bind_socket()
        with multiprocess_folder():  # one /metrics over all workers
            Multiprocess(uvicorn_config, sockets=[socket]).run()
        return

    from grounding_service.server.app import create_app

    failures: list[str] = []
    server: uvicorn.Server | None = None

    def on_failure(message: str) -> None:
        failures.append(message)
        if server is not None:
            server.should_exit = True

    app = create_app(config, grounder_factory, on_failure)
    server = uvicorn.Server(uvicorn.Config(app, **common))
    try:
        server.run()
    except SystemExit:  # uvicorn exits this way when it cannot bind; its log line names the OS error
        server.started = False
    if failures:
        raise ServiceUnavailableError(f"the grounding backend failed to load: {failures[0]}")
    if not server.started:
        raise ServiceUnavailableError(
            f"the server could not start on {config.host}:{config.port} (in use?): pick another with --port"
        )
