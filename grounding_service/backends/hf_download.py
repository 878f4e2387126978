"""Fetching the ``hf`` backend's weights from the Hugging Face Hub (``sgnav models download``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from services.errors import ConfigError, ServiceUnavailableError

#: Weight formats transformers never reads for these PyTorch models; skipping them saves gigabytes.
FOREIGN_WEIGHTS = (
    "*.h5",
    "*.msgpack",
    "*.onnx",
    "*.onnx_data",
    "*.tflite",
    "*.ot",
    "*.mlmodel",
    "openvino*",
    "*.gguf",
)
#: PyTorch pickles, redundant when the repository also ships safetensors.
PICKLED_WEIGHTS = ("*.bin", "*.pt", "*.pth", "*.ckpt")


@dataclass(frozen=True)
class DownloadRequest:
    """What ``sgnav models download`` fetches and where.

    Attributes:
        models: (config field, Hub id) pairs, e.g. ("detector", "IDEA-Research/grounding-dino-tiny").
        cache_dir: Hugging Face cache to fill; ``None``: the library's default cache.
        local_dir: If set, each model also lands in ``local_dir/<name>`` as a plain directory that
            ``hf.detector`` / ``hf.clip`` can point at.
        endpoint: Hub address (a mirror); ``None``: huggingface.co.
    """

    models: tuple[tuple[str, str], ...]
    cache_dir: Path | None = None
    local_dir: Path | None = None
    endpoint: str | None = None


@dataclass(frozen=True)
class DownloadResult:
    """One fetched model."""

    field: str
    repo_id: str
    path: Path
    files: int


def _offline_message(repo_id: str, request: DownloadRequest, error: Exception) -> str:
    from huggingface_hub.errors import DryRunError, LocalEntryNotFoundError

    where = request.endpoint or "the Hugging Face Hub"
    if isinstance(error, DryRunError | LocalEntryNotFoundError):
        cause = "no connection"
    else:
        cause = f"{type(error).__name__}: {(str(error).strip().splitlines() or [''])[0]}"
    return (
        f"cannot reach {where} to fetch {repo_id!r} ({cause}); run `sgnav models download` on a machine "
        "with internet, then copy its cache dir here and set hf.cache_dir (or use --local-dir there and set "
        "hf.detector / hf.clip to the copied directories)"
    )


def _ignore_patterns(repo_id: str, request: DownloadRequest) -> list[str]:
    """Skip foreign formats, and pickles where safetensors exist (one listing request)."""
    from huggingface_hub import snapshot_download

    listing = snapshot_download(repo_id, cache_dir=request.cache_dir, endpoint=request.endpoint, dry_run=True)
    names = [info.filename for info in listing]  # type: ignore[union-attr]
    patterns = list(FOREIGN_WEIGHTS)
    if any(name.endswith(".safetensors") for name in names):
        patterns += PICKLED_WEIGHTS
    return patterns


def download(request: DownloadRequest) -> list[DownloadResult]:
    """Fetch every model of ``request`` (progress bars from huggingface_hub).

    Raises:
        ServiceUnavailableError: The Hub (or mirror) cannot be reached.
        ConfigError: A model id does not exist on the Hub, or needs access rights.
    """
    from huggingface_hub import snapshot_download
    from huggingface_hub.errors import (
        DryRunError,
        GatedRepoError,
        HfHubHTTPError,
        LocalEntryNotFoundError,
        RepositoryNotFoundError,
        RevisionNotFoundError,
    )

    results: list[DownloadResult] = []
    for field, repo_id in request.models:
        target = request.local_dir / repo_id.rsplit("/", 1)[-1] if request.local_dir else None
        try:
            try:
                ignore = _ignore_patterns(repo_id, request)
            except DryRunError as error:
                # The listing hides why the Hub refused (no such repo, gated, offline): unwrap it.
                raise error.__cause__ if error.__cause__ is not None else error from None
            path = Path(
                snapshot_download(
                    repo_id,
                    cache_dir=request.cache_dir,
                    local_dir=target,
                    endpoint=request.endpoint,
                    ignore_patterns=ignore,
                )
            )
        except (GatedRepoError, RepositoryNotFoundError, RevisionNotFoundError) as error:
            raise ConfigError(
                f"--{field} {repo_id!r}: not a model on the Hub, or it needs an access token "
                f"({type(error).__name__})"
            ) from None
        except (DryRunError, LocalEntryNotFoundError, HfHubHTTPError, ConnectionError, TimeoutError) as error:
            raise ServiceUnavailableError(_offline_message(repo_id, request, error)) from None
        except OSError as error:
            if "connect" in str(error).lower() or "resolve" in str(error).lower():
                raise ServiceUnavailableError(_offline_message(repo_id, request, error)) from None
            raise
        except Exception as error:
            # httpx transport errors (refused, DNS, TLS) do not share a base class with the above.
            if type(error).__module__.split(".")[0].startswith("httpx"):
                raise ServiceUnavailableError(_offline_message(repo_id, request, error)) from None
            raise
        files = sum(1 for item in path.rglob("*") if item.is_file())
        results.append(DownloadResult(field=field, repo_id=repo_id, path=path, files=files))
    return results


def config_snippet(results: list[DownloadResult], request: DownloadRequest) -> str:
    """The ``hf:`` section of a grounding config that uses what was just fetched."""
    lines = ["hf:"]
    for result in results:
        if request.local_dir is not None:
            lines.append(f"  {result.field}: {result.path}")
        else:
            lines.append(f"  {result.field}: {result.repo_id}")
    if request.local_dir is None and request.cache_dir is not None:
        lines.append(f"  cache_dir: {request.cache_dir}")
    return "\n".join(lines)


def validate_repo_id(field: str, repo_id: str) -> str:
    """A Hub id looks like 'owner/name' (or 'name'); raise ConfigError otherwise."""
    from huggingface_hub.utils import HFValidationError
    from huggingface_hub.utils import validate_repo_id as check

    try:
        check(repo_id)
    except HFValidationError as error:
        raise ConfigError(
            f"--{field} {repo_id!r}: not a Hub model id ({str(error).splitlines()[0]})"
        ) from None
    return repo_id
