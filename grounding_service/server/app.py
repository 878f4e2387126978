"""The FastAPI app factory. The Grounder is built in the lifespan (never at import) and passed down."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Callable

from fastapi import FastAPI

from grounding_service.server.auth import public_paths
from grounding_service.server.errors import install_error_handlers
from grounding_service.server.metrics import ServiceMiddleware
from grounding_service.server.routes import ground, health, sessions
from grounding_service.server.service import GrounderFactory, GroundingService, default_grounder
from grounding_service.server.settings import ServerConfig

API_DESCRIPTION = """\
Ground an operator's description ("the yellow patrol boat") in a camera frame: the verified target box and
the 8-dim target state z_t = [chi, x, y, w, h, rho, q, eta]. Send frames as multipart (`image` file) or JSON
(`image_b64`). A `session` (vehicle id) keeps z_t's cache age and the description across calls.
"""


def create_app(
    config: ServerConfig | None = None,
    grounder_factory: GrounderFactory = default_grounder,
    on_failure: Callable[[str], None] | None = None,
) -> FastAPI:
    """A grounding server app.

    Args:
        config: server configuration (defaults: lite backend, loopback limits).
        grounder_factory: builds the one Grounder from ``config.grounding`` in the lifespan (tests pass
            one with a chosen backend).
        on_failure: called with the message if the backend fails to load (the CLI stops the server).
    """
    config = config or ServerConfig()
    service = GroundingService(config, grounder_factory, on_failure)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        loader = asyncio.create_task(service.start(), name="sgnav-load-backend")
        if config.workers > 1:
            # Workers share one listening socket: a worker accepts only once warm, so no request (and no
            # /readyz probe) reaches one that is still loading while its siblings serve.
            await asyncio.shield(loader)
        sweeper = asyncio.create_task(service.sweep_forever(), name="sgnav-sweep-sessions")
        try:
            yield
        finally:
            for task in (sweeper, loader):
                task.cancel()
            await asyncio.gather(sweeper, loader, return_exceptions=True)
            await service.close()

    app = FastAPI(
        title="SGNav grounding service",
        version="0.1.0",
        description=API_DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.service = service
    install_error_handlers(app)
    token = config.token.get_secret_value() if config.token is not None else None
    public = public_paths(config.public_docs)
    app.add_middleware(
        ServiceMiddleware,
        metrics=service.metrics,
        max_body_bytes=config.limits.max_body_bytes,
        token=token,
        body_timeout_s=config.http.body_timeout_s,
        public_paths=public,
    )
    app.include_router(ground.router)
    app.include_router(sessions.router)
    app.include_router(health.router)
    _declare_bearer(app, public)
    return app


def _declare_bearer(app: FastAPI, public: frozenset[str]) -> None:
    """Describe the optional bearer token in OpenAPI (the middleware enforces it before reading bodies)."""
    from fastapi.openapi.utils import get_openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title, version=app.version, description=app.description, routes=app.routes
            )
            schema.setdefault("components", {})["securitySchemes"] = {
                "bearer": {"type": "http", "scheme": "bearer"}
            }
            for path, operations in schema.get("paths", {}).items():
                if path not in public:
                    for operation in operations.values():
                        operation["security"] = [
                            {"bearer": []},
                            {},
                        ]  # needed only when the server has a token
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app_from_json(config_json: str, grounder_factory: GrounderFactory = default_grounder) -> FastAPI:
    """``create_app`` from a JSON config: the picklable factory each ``--workers`` process calls."""
    return create_app(ServerConfig.model_validate_json(config_json), grounder_factory)
