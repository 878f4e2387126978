"""Loading pydantic-validated configuration files (YAML or JSON)."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from services.errors import ConfigError

ModelT = TypeVar("ModelT", bound=BaseModel)


def describe_validation_error(error: ValidationError, source: str) -> str:
    """One line naming the first invalid field, its value and the reason."""
    first = error.errors()[0]
    field = ".".join(str(part) for part in first["loc"]) or "<root>"
    value = first.get("input")
    shown = repr(value) if not isinstance(value, dict | list) else type(value).__name__
    more = f" (+{error.error_count() - 1} more)" if error.error_count() > 1 else ""
    return f"{source}: field '{field}' = {shown}: {first['msg']}{more}"


def validate(model: type[ModelT], data: object, source: str) -> ModelT:
    """Validate ``data`` into ``model``, raising ``ConfigError`` with a one-line message."""
    try:
        return model.model_validate(data)
    except ValidationError as error:
        raise ConfigError(describe_validation_error(error, source)) from None


def load_file(model: type[ModelT], path: str | Path) -> ModelT:
    """Read a YAML or JSON file and validate it into ``model``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML/JSON: {error}".splitlines()[0]) from None
    return validate(model, data, str(path))
