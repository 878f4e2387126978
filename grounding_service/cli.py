"""``sgnav ground --image PATH --description TEXT [...]``: ground descriptions in one image file.

With ``--json`` it prints the contract's GroundingResult (one object; a list when ``--description``
repeats), else a readable summary. Sub-commands (``stream``) are registered on the same group.
"""

from __future__ import annotations

import json
import struct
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

#: Images above this many pixels are refused before they are decoded.
MAX_IMAGE_PIXELS = 40_000_000
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8"
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class BackendChoice(StrEnum):
    lite = "lite"
    hf = "hf"


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's SOF marker, or None if none is found."""
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7 or marker == 0xFF:
            i += 1 if marker == 0xFF else 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF:
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        i += 2 + length
    return None


def image_header(data: bytes, source: str) -> tuple[str, int, int]:
    """Format ("png" | "jpeg") and size (width, height) read from a file's header and checked.

    Raises:
        InputError: not PNG/JPEG, truncated, zero-size or larger than ``MAX_IMAGE_PIXELS``.
    """
    if data.startswith(_PNG_MAGIC):
        if len(data) < 33 or data[12:16] != b"IHDR":
            raise InputError(f"{source}: PNG header is truncated")
        width, height = struct.unpack(">II", data[16:24])
        if b"IEND" not in data[-16:]:
            raise InputError(f"{source}: PNG file is truncated (no IEND chunk)")
        kind = "png"
    elif data.startswith(_JPEG_MAGIC):
        size = _jpeg_size(data)
        if size is None:
            raise InputError(f"{source}: JPEG has no frame header (truncated or corrupt)")
        width, height = size
        if not data.rstrip(b"\x00\r\n ").endswith(b"\xff\xd9"):
            raise InputError(f"{source}: JPEG file is truncated (no end-of-image marker)")
        kind = "jpeg"
    else:
        raise InputError(f"{source}: not a PNG or JPEG file")
    if width == 0 or height == 0:
        raise InputError(f"{source}: image has zero size ({width}x{height})")
    if width * height > MAX_IMAGE_PIXELS:
        raise InputError(
            f"{source}: image is {width}x{height} = {width * height / 1e6:.1f} MP; "
            f"the limit is {MAX_IMAGE_PIXELS / 1e6:.0f} MP"
        )
    return kind, width, height


def decode_image(path: Path) -> np.ndarray:
    """Read a PNG/JPEG file as RGB (grayscale, alpha and 16-bit pixels kept for the pipeline to convert)."""
    import cv2
    import numpy as np

    path = Path(path)
    if not path.is_file():
        raise InputError(f"--image {path}: no such file")
    data = path.read_bytes()
    image_header(data, str(path))
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(f"{path}: the image could not be decoded (corrupt PNG/JPEG)")
    if image.ndim == 3 and image.shape[2] == 3:
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.ndim == 3 and image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
    return np.ascontiguousarray(image)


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
    """Ground each description in the image file, in order (one Grounder, stateless calls)."""
    from grounding_service.pipeline import Grounder

    if not descriptions:
        raise InputError("give at least one --description")
    image = decode_image(image_path)
    grounder = Grounder(config, backend)
    grounder.warmup()  # load weights first, so timings_ms shows the pass itself
    return [grounder.ground(image, text) for text in descriptions]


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
