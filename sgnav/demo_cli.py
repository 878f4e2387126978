"""``sgnav demo`` (the main job) and ``sgnav up`` (the loop as separate processes)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

DescriptionOpt = Annotated[
    str | None, typer.Option("--description", help="Operator's target description (default: the task's).")
]
TaskOpt = Annotated[
    int,
    typer.Option(
        "--task", min=1, max=3, help="Task 1 magenta marker, 2 large green buoy, 3 yellow patrol boat."
    ),
]
LayoutOpt = Annotated[str, typer.Option("--layout", help="Port layout A-D (A is the training layout).")]
SeedOpt = Annotated[
    int, typer.Option("--seed", min=0, help="Episode seed: the same seed gives the same episode.")
]


def demo(
    description: DescriptionOpt = None,
    task: TaskOpt = 1,
    layout: LayoutOpt = "A",
    seed: SeedOpt = 0,
    distractors: Annotated[
        str, typer.Option("--distractors", help="none|colour|shape|semantic|all")
    ] = "none",
    protocol: Annotated[
        str,
        typer.Option(
            "--protocol",
            help="Scene protocol: paper (the paper's placements) or randomised (placements, start, "
            "traffic and weather drawn from the seed)",
        ),
    ] = "paper",
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("sgnav-demo"),
    policy_seed: Annotated[
        int, typer.Option("--policy-seed", min=0, help="Which shipped SGNav checkpoint.")
    ] = 0,
    video: Annotated[str, typer.Option("--video", help="mp4 or gif.")] = "mp4",
    record: Annotated[
        Path | None, typer.Option("--record", help="Also record the episode as this MCAP file (Foxglove).")
    ] = None,
) -> None:
    """Run one SGNav episode in the embedded simulator; write its trajectory, onboard video and record."""
    from services.config import validate
    from sgnav.demo import DemoConfig, run_demo

    options = {
        "description": description,
        "task": task,
        "layout": layout,
        "seed": seed,
        "distractors": distractors,
        "protocol": protocol,
        "out": out,
        "policy_seed": policy_seed,
        "video": video,
        "record": record,
    }
    run_demo(validate(DemoConfig, options, "sgnav demo"))


def up(
    config: Annotated[
        Path | None, typer.Option("--config", help="Loop config (default services/deploy/loop.yaml).")
    ] = None,
    description: DescriptionOpt = None,
    task: Annotated[int | None, typer.Option("--task", min=1, max=3)] = None,
    seed: Annotated[int | None, typer.Option("--seed", min=0)] = None,
    keep_up: Annotated[
        bool,
        typer.Option(
            "--keep-up",
            help="Run only the simulator and grounding server, for external vehicles, until Ctrl-C.",
        ),
    ] = False,
    log_dir: Annotated[Path, typer.Option("--log-dir", help="Per-process logs.")] = Path("sgnav-up-logs"),
    timeout_s: Annotated[
        float | None, typer.Option("--timeout-s", help="Give up on the episode after this long.")
    ] = None,
    view: Annotated[
        bool, typer.Option("--view", help="Serve the loop live to Foxglove (ws://127.0.0.1:--view-port).")
    ] = False,
    view_port: Annotated[int, typer.Option("--view-port", min=0, max=65535, help="Foxglove port.")] = 8765,
    record: Annotated[
        Path | None, typer.Option("--record", help="Record the loop from the bus to this MCAP file.")
    ] = None,
) -> None:
    """Start simulator, grounding server and controller as separate processes on loopback; run one episode."""
    from rich.console import Console
    from rich.table import Table

    from sgnav.loop import load_loop_config
    from sgnav.up import run_up

    loop = load_loop_config(config)
    overrides = {
        k: v for k, v in {"description": description, "task": task, "seed": seed}.items() if v is not None
    }
    loop = loop.model_copy(update=overrides)
    outcome, exits = run_up(
        loop, log_dir, keep_up=keep_up, timeout_s=timeout_s, view=view, view_port=view_port, record=record
    )
    console = Console()
    table = Table(title="sgnav up: processes")
    table.add_column("process")
    table.add_column("exit codes")
    table.add_column("log")
    for role, codes in exits.items():
        table.add_row(role, ", ".join(str(c) for c in codes) or "-", str(log_dir / f"{role}.log"))
    console.print(table)
    if not keep_up:
        if outcome is None:
            console.print("[red]episode did not finish[/]")
            raise typer.Exit(1)
        console.print(f"outcome: [bold]{outcome.outcome}[/] after {outcome.steps} steps")
        if outcome.outcome != "success":
            raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add ``demo`` and ``up`` to the top level."""
    app.command("demo")(demo)
    app.command("up")(up)
