"""``sgnav eval``: the paper's experiments, every metric and the runtime table; ``sgnav eval report
--from DIR``: the tables and plots again, from a run's per-episode records alone."""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add the top-level ``eval`` command (with its ``report`` sub-command) to ``app``."""
    group = typer.Typer(
        help="Run the paper's experiments (or, with 'report', re-derive a run's tables from its records)."
    )
    group.callback(invoke_without_command=True)(eval_command)
    group.command("report")(report_command)
    app.add_typer(group, name="eval")


def eval_command(
    ctx: typer.Context,
    experiment: Annotated[
        str, typer.Option(help="1|2|3|4|5|runtime|all, or a comma list (e.g. 1,5)")
    ] = "all",
    episodes: Annotated[
        int, typer.Option(min=1, help="Episodes per policy seed and setting (paper: 100)")
    ] = 100,
    seeds: Annotated[str, typer.Option(help="Policy seeds, comma-separated (paper: three)")] = "0,1,2",
    protocol: Annotated[
        str,
        typer.Option(
            help="Scene protocol: paper (the paper's placements) or randomised (placements, start, "
            "traffic and weather drawn per episode: this project's benchmark)"
        ),
    ] = "paper",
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
    record_gallery: Annotated[
        bool, typer.Option(help="Also record each gallery episode to gallery/<outcome>.mcap (Foxglove)")
    ] = False,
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
            "or on --ray-address (needs the ray extra of the package)",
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
    """Run the paper's experiments (section 4.2 protocol) and write CSVs, tables, figures, a gallery
    and the compressed per-episode records (records/*.jsonl.xz)."""
    if ctx.invoked_subcommand is not None:
        return
    from services.config import validate
    from sgnav.evaluation.config import EvalConfig
    from sgnav.evaluation.experiments import parse_seeds, select
    from sgnav.evaluation.runner import run

    config = validate(
        EvalConfig,
        {
            "experiments": select(experiment),
            "protocol": protocol,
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
            "record_gallery": record_gallery,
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
    _one_thread()
    import threading

    from services.signals import stop_on_signals

    # SIGINT / SIGTERM (Ctrl-C, kill, docker stop) end the run after the episodes in flight, so its
    # time and records are counted as for a --limit stop.
    with stop_on_signals(threading.Event()) as stop:
        result = run(config, command=command, ray=ray_options, stop=stop)
    if not result.complete:
        reason = "stopped by a signal" if stop.is_set() else "stopped"
        typer.echo(
            f"{reason} after {result.new_episodes} new episodes; {result.missing} to go: "
            f"run again with --resume --out {config.out}"
        )
        return
    typer.echo(f"wrote {', '.join(f'{n}.csv' for n in result.rows)} and results.md to {config.out}")
    if docs is not None:
        from sgnav.evaluation.report import publish

        typer.echo(f"wrote {publish(config.out, docs)}")


def _one_thread() -> None:
    """One torch and one OpenCV thread in this process (worker processes set their own): on a few
    shared cores their thread pools only contend, several times slower per episode."""
    import cv2
    import torch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


def report_command(
    source: Annotated[
        Path,
        typer.Option(
            "--from",
            help="A run folder (records/*.jsonl.xz, run.json) written by sgnav eval",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path | None, typer.Option(help="Where the CSVs, plots and results.md go (default: --from)")
    ] = None,
    docs: Annotated[
        Path | None,
        typer.Option(help="Also regenerate DOCS/results.md (paper) or DOCS/results-randomised.md"),
    ] = None,
    plots: Annotated[bool, typer.Option(help="Draw figures")] = True,
) -> None:
    """Re-derive a run's tables (CSVs, results.md) and plots from its per-episode records alone."""
    from services.errors import ConfigError
    from sgnav.evaluation.report import publish, report_from

    if not source.is_dir():
        raise ConfigError(f"--from {source}: no such folder")
    rows = report_from(source, out, plots=plots)
    target = out or source
    typer.echo(f"re-derived {', '.join(f'{n}.csv' for n in rows)} and results.md in {target}")
    if docs is not None:
        typer.echo(f"wrote {publish(target, docs)}")
