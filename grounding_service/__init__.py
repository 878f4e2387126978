"""Language-grounded target resolution: description -> prompts -> boxes -> filtering -> verification -> z_t.

The public names load lazily, so that importing a light submodule (the CLI, the vocabulary) does not
pull in OpenCV or the pipeline.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from grounding_service.config import GroundingConfig
    from grounding_service.pipeline import Grounder, load_backend

__all__ = [
    "Grounder",
    "GroundingConfig",
    "load_backend",
]

_HOMES = {
    "Grounder": "grounding_service.pipeline",
    "load_backend": "grounding_service.pipeline",
    "GroundingConfig": "grounding_service.config",
}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        return getattr(import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'grounding_service' has no attribute {name!r}")
