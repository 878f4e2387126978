"""``sgnav models download``: fetch the ``hf`` backend's detector and CLIP weights."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from grounding_service.backends.hf_config import DEFAULT_CLIP, DEFAULT_DETECTOR


def run_download(
    detector: str = DEFAULT_DETECTOR,
    clip: str = DEFAULT_CLIP,
    cache_dir: Path | None = None,
    local_dir: Path | None = None,
    endpoint: str | None = None,
) -> list:
    """Download both models and print the config section that uses them.

    Returns:
        The ``DownloadResult`` of each model, detector first.

    Raises:
        ServiceUnavailableError: No connection to the Hub (offline machine).
        ConfigError: An id is malformed or not on the Hub.
    """
    from rich.console import Console

    from grounding_service.backends.hf_download import (
        DownloadRequest,
        config_snippet,
        download,
        validate_repo_id,
    )

    request = DownloadRequest(
        models=(
            ("detector", validate_repo_id("detector", detector)),
            ("clip", validate_repo_id("clip", clip)),
        ),
        cache_dir=cache_dir,
        local_dir=local_dir,
        endpoint=endpoint,
    )
    results = download(request)
    console = Console(soft_wrap=True)  # paths and the YAML snippet must stay copyable
    for result in results:
        console.print(f"[green]fetched[/green] {result.repo_id} -> {result.path} ({result.files} files)")
    console.print("Use them in a grounding config (backend: hf):")
    console.print(config_snippet(results, request), markup=False, highlight=False)
    return results


def register(app: typer.Typer) -> None:
    """Add ``download`` to the ``models`` group."""

    @app.command("download")
    def download_command(
        detector: Annotated[
            str,
            typer.Option(
                help="Detector Hub id (GroundingDINO, or an OWLv2 id such as "
                "google/owlv2-base-patch16-ensemble)."
            ),
        ] = DEFAULT_DETECTOR,
        clip: Annotated[str, typer.Option(help="CLIP Hub id.")] = DEFAULT_CLIP,
        cache_dir: Annotated[
            Path | None,
            typer.Option(
                help="Hugging Face cache dir to fill (default: the library's cache); set hf.cache_dir to it."
            ),
        ] = None,
        local_dir: Annotated[
            Path | None,
            typer.Option(
                help="Also save each model as a plain directory DIR/<name>, for hf.detector / hf.clip."
            ),
        ] = None,
        endpoint: Annotated[
            str | None, typer.Option(help="Hub mirror URL (default: huggingface.co).")
        ] = None,
    ) -> None:
        """Fetch the hf backend's weights (needs internet; about 1.3 GB for the defaults)."""
        run_download(
            detector=detector, clip=clip, cache_dir=cache_dir, local_dir=local_dir, endpoint=endpoint
        )
