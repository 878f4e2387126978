"""``sgnav ground --image PATH --description TEXT [...]``: ground descriptions in one image file.

With ``--json`` it prints the contract's GroundingResult (one object; a list when ``--description``
repeats), else a readable summary; either way ``timings_ms`` is a warm pass (see :func:`run`).
Sub-commands (``stream``) are registered on the same group.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from enum import StrEnum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from services.errors import InputError

if TYPE_CHECKING:
    import numpy as np

    from grounding_service.backends.base import GroundingBackend
    from grounding_service.config import GroundingConfig
    from services.contract import GroundingResult


class BackendChoice(StrEnum):
    lite = "lite"
    hf = "hf"


def decode_image(path: Path) -> np.ndarray:
    """Read a PNG/JPEG file as RGB (grayscale, alpha and 16-bit pixels kept for the pipeline to convert).

    The file's size, and the image size its header declares, are checked against the project's limits
    (``services.images``) before any pixel is decoded.

    Raises:
        InputError: no such file; not PNG/JPEG; truncated or corrupt; over the limits.
    """
    from services import images

    path = Path(path)
    if not path.is_file():
        raise InputError(f"--image {path}: no such file")
    size = path.stat().st_size
    if size > images.MAX_IMAGE_FILE_BYTES:
        raise images.ImageTooLargeError(
            f"{path} is {size} bytes; the limit is {images.MAX_IMAGE_FILE_BYTES} bytes per image file"
        )
    return images.decode(path.read_bytes(), source=str(path))


def build_config(config_file: Path | None = None, backend: str | None = None) -> GroundingConfig:
    """The grounding config from an optional YAML/JSON file, with ``--backend`` on top."""
    from grounding_service.config import GroundingConfig
    from services.config import load_file, validate

    config = load_file(GroundingConfig, config_file) if config_file is not None else GroundingConfig()
    if backend is not None:
        config = validate(GroundingConfig, {**config.model_dump(), "backend": backend}, "--backend")
    return config


def run(
    image_path: Path,
    descriptions: list[str],
    config: GroundingConfig,
    backend: GroundingBackend | None = None,
) -> list[GroundingResult]:
    """Ground each description in the image file, in order (one Grounder, stateless calls).

    Each description is grounded twice and the second result returned, so its ``timings_ms`` are a
    warm refresh as a running server or stream sees it (weights loaded, the sentence encoder and
    the description's prompt embeddings cached), not the one-off cost of a first call.
    """
    from grounding_service.pipeline import Grounder

    if not descriptions:
        raise InputError("give at least one --description")
    image = decode_image(image_path)
    grounder = Grounder(config, backend)
    grounder.warmup()
    results = []
    for text in descriptions:
        grounder.ground(image, text)  # warm-up pass: first-use costs stay out of timings_ms
        results.append(grounder.ground(image, text))
    return results


def render_json(results: list[GroundingResult]) -> str:
    """One JSON object for one description, a list for several (the CLI contract)."""
    payload: Any = [r.model_dump(mode="json") for r in results]
    return json.dumps(payload[0] if len(payload) == 1 else payload, indent=2)


def print_summary(results: list[GroundingResult], echo: Callable[[Any], None] | None = None) -> None:
    """A readable summary of each result (rich tables)."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    out = echo or console.print
    for result in results:
        target = result.target
        head = (
            f"[bold green]target[/] {target.phrase!r} box {[round(v, 1) for v in target.box]} "
            f"q={target.score:.3f}"
            if target
            else "[bold yellow]no target[/]"
        )
        out(f"[bold]{result.description}[/]  ->  {head}")
        out("z_t = [" + ", ".join(f"{v:.3f}" for v in result.z_t) + "]")
        table = Table(
            "box (px)", "phrase", "det", "sim", "rejected by", title="candidates", title_justify="left"
        )
        for c in result.candidates:
            sim = "-" if c.similarity is None else f"{c.similarity:.3f}"
            table.add_row(
                str([round(v) for v in c.box]), c.phrase, f"{c.det_score:.3f}", sim, c.rejected_by or "kept"
            )
        out(table)
        out(f"P+: {', '.join(result.prompts.positive) or '-'}")
        out(f"P-: {len(result.prompts.negative)} terms")
        out("timings (ms): " + ", ".join(f"{k} {v:.2f}" for k, v in result.timings_ms.items()))


def ground_command(
    ctx: typer.Context,
    image: Annotated[Path | None, typer.Option("--image", help="PNG or JPEG file to ground in.")] = None,
    description: Annotated[
        list[str] | None, typer.Option("--description", "-d", help="Target description; repeat for several.")
    ] = None,
    backend: Annotated[
        BackendChoice | None, typer.Option(help="Backend (default: the config's, 'lite').")
    ] = None,
    config_file: Annotated[
        Path | None, typer.Option("--config", help="GroundingConfig YAML/JSON file.")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the GroundingResult JSON.")] = False,
) -> None:
    """Ground a description in an image: target box and z_t (sub-command: stream)."""
    if ctx.invoked_subcommand is not None:
        return
    if image is None:
        typer.echo(ctx.get_help())
        raise InputError("sgnav ground needs --image PATH and --description TEXT (or a sub-command)")
    config = build_config(config_file, backend.value if backend else None)
    results = run(image, list(description or []), config)
    if as_json:
        typer.echo(render_json(results))
    else:
        print_summary(results)


def register(app: typer.Typer) -> None:
    """Make ``sgnav ground`` itself the grounding command; sub-commands stay available."""
    app.callback(invoke_without_command=True)(ground_command)
