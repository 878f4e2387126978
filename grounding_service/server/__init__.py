"""The grounding HTTP server: ``create_app(ServerConfig)``; ``sgnav serve`` runs it under uvicorn.

Imports stay lazy so that ``import grounding_service.server.settings`` does not pull in FastAPI.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from grounding_service.server.app import create_app
    from grounding_service.server.settings import ServerConfig

__all__ = ["ServerConfig", "create_app"]


def __getattr__(name: str) -> Any:
    if name == "create_app":
        from grounding_service.server.app import create_app

        return create_app
    if name == "ServerConfig":
        from grounding_service.server.settings import ServerConfig

        return ServerConfig
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
