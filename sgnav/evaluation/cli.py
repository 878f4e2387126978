"""``sgnav eval``: the paper's experiments, every metric and the runtime table."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the top-level ``eval`` command to ``app``."""
    app.command("eval")(eval_command)


def eval_command(
    experiment: Annotated[
        str, typer.Option(help="1|2|3|4|5|runtime|all, or a comma list (e.g. 1,5)")
    ] = "all",
    episodes: Annotated[
        int, typer.Option(min=1, help="Episodes per policy seed and setting (paper: 100)")
    ] = 100,
    seeds: Annotated[str, typer.Option(help="Policy seeds, comma-separated (paper: three)")] = "0,1,2",
    out: Annotated[
        Path, typer.Option(help="Output folder: episodes/, CSVs, results.md, plots/, gallery/")
    ] = Path("runs/eval"),
    resume: Annotated[bool, typer.Option(help="Continue a killed or limited run in --out")] = False,
    checkpoint_dir: Annotated[Path | None, typer.Option(help="Policy checkpoints (default: shipped)")] = None,
    workers: Annotated[int, typer.Option(min=1, max=32, help="Episode worker processes")] = 1,
    backend: Annotated[str, typer.Option(help="Grounding backend: lite or hf")] = "lite",
    grounding_config: Annotated[Path | None, typer.Option(help="GroundingConfig YAML")] = None,
    runtime_frames: Annotated[
        int, typer.Option(min=1, help="Runtime refresh frames per task (paper: 1000)")
    ] = 1000,
    max_episode_steps: Annotated[
        int | None, typer.Option(min=1, help="Step limit per episode (default: the environment's)")
    ] = None,
    limit: Annotated[
        int | None, typer.Option(min=0, help="Stop after this many new episodes (resume later)")
    ] = None,
    plots: Annotated[bool, typer.Option(help="Draw figures")] = True,
    gallery: Annotated[bool, typer.Option(help="Replay episodes for the grounding gallery")] = True,
    policy_factory: Annotated[
        str,
        typer.Option(
            help="module:function(method, seed, checkpoint_dir) giving policies; "
            "'sgnav.evaluation.scripted:load' is a hand-written steering policy"
        ),
    ] = "control_client.policies:load_policy",
    docs: Annotated[
        Path | None, typer.Option(help="Also regenerate DOCS/results.md and DOCS/images/results/")
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show the progress bar")] = True,
    ray: Annotated[
        bool,
        typer.Option(
            "--ray",
            help="Run the episodes as Ray tasks: on a local Ray instance with --workers CPUs, "
            "or on --ray-address (pip install -e '.[ray]')",
        ),
    ] = False,
    ray_address: Annotated[
        str | None,
        typer.Option(
            help="With --ray (implies it): auto (this machine's cluster), ray://HOST:10001 or local "
            "(default: $RAY_ADDRESS if set, else local)"
        ),
    ] = None,
    ray_dashboard: Annotated[bool, typer.Option(help="Start Ray's dashboard with a local instance")] = False,
) -> None:
    """Run the paper's experiments (section 4.2 protocol) and write CSVs, tables, figures and a gallery."""
    from services.config import validate
    from sgnav.evaluation.config import EvalConfig
    from sgnav.evaluation.experiments import parse_seeds, select
    from sgnav.evaluation.runner import run

    config = validate(
        EvalConfig,
        {
            "experiments": select(experiment),
            "episodes": episodes,
            "seeds": parse_seeds(seeds),
            "out": out,
            "resume": resume,
            "checkpoint_dir": checkpoint_dir,
            "workers": workers,
            "backend": backend,
            "grounding_config": grounding_config,
            "runtime_frames": runtime_frames,
            "limit": limit,
            "max_episode_steps": max_episode_steps,
            "plots": plots,
            "gallery": gallery,
            "policy_factory": policy_factory,
            "progress": progress,
        },
        "sgnav eval",
    )
    command = "sgnav " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["eval"] else None
    ray_options = None
    if ray or ray_address is not None:
        from services.ray_cluster import RaySettings
        from sgnav.evaluation.ray_backend import RayOptions

        ray_options = RayOptions(RaySettings(address=ray_address, dashboard=ray_dashboard))
    result = run(config, command=command, ray=ray_options)
    if not result.complete:
        typer.echo(
            f"stopped after {result.new_episodes} new episodes; {result.missing} to go: "
            f"run again with --resume --out {config.out}"
        )
        return
    typer.echo(f"wrote {', '.join(f'{n}.csv' for n in result.rows)} and results.md to {config.out}")
    if docs is not None:
        from sgnav.evaluation.report import publish

        typer.echo(f"wrote {publish(config.out, docs)}")
