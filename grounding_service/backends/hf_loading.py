"""Loading the ``hf`` backend's models through transformers' ``from_pretrained``.

Every failure to find weights becomes one ``ModelNotFoundError`` that says how to get them.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from grounding_service.backends.hf_config import HFBackendConfig
from services.errors import ConfigError, ModelNotFoundError

T = TypeVar("T")

#: What a user types on a machine with internet to fetch weights (``sgnav models download``).
DOWNLOAD_COMMAND = "sgnav models download"


def resolve_device(requested: str) -> str:
    """Pick the torch device for ``requested`` ("auto": cuda, then mps, then cpu).

    Raises:
        ConfigError: An explicit accelerator was requested but is not available.
    """
    import torch

    if requested == "auto":
        if torch.cuda.is_available():
            return "cuda"
        if torch.backends.mps.is_available():
            return "mps"
        return "cpu"
    if requested.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"hf.device = {requested!r}: CUDA is not available here; use 'auto' or 'cpu'")
        index = int(requested.split(":")[1]) if ":" in requested else 0
        if index >= torch.cuda.device_count():
            raise ConfigError(
                f"hf.device = {requested!r}: only {torch.cuda.device_count()} CUDA device(s) here"
            )
    if requested == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("hf.device = 'mps': MPS is not available here; use 'auto' or 'cpu'")
    return requested


def resolve_dtype(device: str, fp16: bool) -> Any:
    """float16 on CUDA when ``fp16`` is set, float32 everywhere else."""
    import torch

    return torch.float16 if fp16 and device.startswith("cuda") else torch.float32


def looks_like_path(name: str) -> bool:
    """True when ``name`` is meant as a filesystem path rather than a Hub id."""
    return name.startswith(("/", "./", "../", "~", ".\\")) or Path(name).expanduser().exists()


def missing_weights_message(field: str, name: str, config: HFBackendConfig, reason: str) -> str:
    """One line saying which model is missing and the two ways to get it."""
    if looks_like_path(name) and not Path(name).expanduser().is_dir():
        return (
            f"hf.{field} = {name!r}: no such model directory; point it at a directory saved with "
            f"save_pretrained, or at a Hub id fetched with `{DOWNLOAD_COMMAND}`"
        )
    cache = config.cache_dir or "the default Hugging Face cache"
    flag = "--detector" if field == "detector" else "--clip"
    return (
        f"hf.{field} = {name!r}: weights not found ({reason}) in {cache}; run "
        f"`{DOWNLOAD_COMMAND} {flag} {name}` on a machine with internet (then copy its cache dir here "
        f"and set hf.cache_dir), or set hf.{field} to a local directory holding the saved model"
    )


def load_pretrained(
    factory: Callable[..., T], name: str, field: str, config: HFBackendConfig, **kwargs: Any
) -> T:
    """``factory.from_pretrained(name, ...)`` with the cache and offline settings of ``config``.

    Args:
        factory: A transformers class (or Auto class) with ``from_pretrained``.
        name: Hub id or local directory.
        field: The config field ``name`` came from ("detector" or "clip"), for messages.
        config: The backend settings (cache dir, download permission).
        **kwargs: Passed on (``dtype`` ...).

    Raises:
        ModelNotFoundError: The weights or processor files are not there.
    """
    if looks_like_path(name) and not Path(name).expanduser().is_dir():
        raise ModelNotFoundError(missing_weights_message(field, name, config, "no such directory"))
    source = str(Path(name).expanduser()) if looks_like_path(name) else name
    try:
        return factory.from_pretrained(  # type: ignore[attr-defined]
            source, cache_dir=config.cache_dir, local_files_only=not config.allow_download, **kwargs
        )
    except (OSError, ValueError) as error:
        # transformers reports absent files as OSError (EnvironmentError) and an unusable
        # directory (no config.json model_type) as ValueError.
        reason = str(error).strip().splitlines()[0][:160] if str(error).strip() else type(error).__name__
        raise ModelNotFoundError(missing_weights_message(field, name, config, reason)) from error
