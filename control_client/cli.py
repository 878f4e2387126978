"""``sgnav train`` and ``sgnav control run`` (heavy imports happen inside the commands)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated, Any

import typer

from services.errors import ConfigError


def _read_yaml(path: Path | None) -> dict[str, Any]:
    """A config file's top-level mapping (fields of ``TrainConfig``), or {}."""
    if path is None:
        return {}
    import yaml

    if not path.is_file():
        raise ConfigError(f"--config {path}: no such file")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as error:
        raise ConfigError(f"--config {path}: not valid YAML: {str(error).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ConfigError(
            f"--config {path}: expected a mapping of training settings, got {type(data).__name__}"
        )
    return data


def _setup_logging() -> None:
    from rich.console import Console
    from rich.logging import RichHandler

    logging.basicConfig(
        level=logging.INFO,
        format="%(message)s",
        handlers=[RichHandler(console=Console(stderr=True), show_path=False)],
        force=True,
    )
    # httpx logs every request at INFO: one line per grounding call would drown the client's own log.
    logging.getLogger("httpx").setLevel(logging.WARNING)


def train(
    method: Annotated[str, typer.Option(help="sgnav | oracle | no_target | vision_only")] = "sgnav",
    seed: Annotated[int, typer.Option(min=0, help="Random seed of the run")] = 0,
    preset: Annotated[
        str, typer.Option(help="Budget preset: paper (9,000 episodes) | quick (shipped) | ci")
    ] = "paper",
    timesteps: Annotated[
        int | None, typer.Option(min=1, help="Budget in environment steps (overrides the preset)")
    ] = None,
    episodes: Annotated[
        int | None, typer.Option(min=1, help="Budget in episodes (overrides the preset)")
    ] = None,
    n_envs: Annotated[int | None, typer.Option(min=1, help="Parallel environments")] = None,
    vec_env: Annotated[str | None, typer.Option(help="dummy (one process) | subproc")] = None,
    out: Annotated[Path | None, typer.Option(help="Where the final zips and run records go")] = None,
    runs_dir: Annotated[Path | None, typer.Option(help="TensorBoard logs and periodic checkpoints")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from the newest periodic checkpoint")] = False,
    config: Annotated[
        Path | None, typer.Option(help="YAML file of training settings (TrainConfig fields)")
    ] = None,
    eval_episodes: Annotated[
        int | None, typer.Option(min=0, help="Quick evaluation episodes per task")
    ] = None,
    all_: Annotated[
        bool, typer.Option("--all", help="Train the whole Exp-1 set: 4 methods x 3 seeds")
    ] = False,
    parallel: Annotated[int, typer.Option(min=1, max=8, help="With --all: runs side by side")] = 1,
) -> None:
    """Train PPO policies (one method and seed, or --all) with perception in the loop."""
    from control_client.training import build_config, run_training

    base = _read_yaml(config)
    overrides = {
        "timesteps": timesteps,
        "episodes": episodes,
        "n_envs": n_envs,
        "vec_env": vec_env,
        "out": out,
        "runs_dir": runs_dir,
        "eval_episodes_per_task": eval_episodes,
    }
    cfg = build_config(
        preset, base, **overrides, method=None if all_ else method, seed=None if all_ else seed
    )
    _setup_logging()
    if all_:
        from control_client.train_all import run_all

        manifest = run_all(preset, base, overrides, parallel=parallel, resume=resume)
        from control_client.train_all import manifest_table

        typer.echo(manifest_table(manifest))
        typer.echo(f"trained {len(manifest['checkpoints'])} checkpoints into {cfg.out}")
    else:
        record = run_training(cfg, resume=resume)
        typer.echo(
            f"{cfg.out / (cfg.run_name + '.zip')}: {record['timesteps']} steps, {record['episodes']} episodes"
        )


control_app = typer.Typer(
    help="The runtime control client: policy at control rate, grounding asynchronously.", no_args_is_help=True
)


@control_app.command("run")
def control_run(
    description: Annotated[str, typer.Option(help="The operator's target description")],
    vehicle: Annotated[str, typer.Option(help="Vehicle id on the bus")] = "asv0",
    grounding: Annotated[str, typer.Option(help="'inproc' or the grounding server URL")] = "inproc",
    rate_hz: Annotated[float, typer.Option(help="Control rate (Hz)")] = 10.0,
    refresh_every: Annotated[int, typer.Option(min=1, help="Control steps between grounding requests")] = 5,
    safe_stop_after_s: Annotated[
        float, typer.Option(help="Seconds without a valid target before a safe stop")
    ] = 3.0,
    method: Annotated[str, typer.Option(help="sgnav | no_target | vision_only")] = "sgnav",
    seed: Annotated[int, typer.Option(min=0, help="Policy seed (which checkpoint)")] = 0,
    checkpoint_dir: Annotated[Path | None, typer.Option(help="Directory of {method}_seed{seed}.zip")] = None,
    lockstep: Annotated[
        bool, typer.Option(help="One command per simulator state (deterministic episodes)")
    ] = False,
    grounding_timeout_s: Annotated[float, typer.Option(help="Per-request grounding timeout (s)")] = 2.0,
    max_steps: Annotated[int | None, typer.Option(min=1, help="Stop after this many commands")] = None,
    listen: Annotated[str | None, typer.Option(help="Zenoh endpoints to listen on, comma-separated")] = None,
    connect: Annotated[
        str | None, typer.Option(help="Zenoh endpoints to connect to, comma-separated")
    ] = None,
    mode: Annotated[str, typer.Option(help="Zenoh mode: peer | client")] = "peer",
) -> None:
    """Drive a vehicle: camera and state from Zenoh in, commands out."""
    from control_client.client import ControlConfig, run_control
    from services.bus import BusConfig, parse_endpoints
    from services.config import validate

    if method == "oracle":
        raise ConfigError(
            "method 'oracle' needs simulator ground truth, which the control client never has: "
            "use sgnav, no_target or vision_only"
        )
    bus = {"mode": mode, "listen": parse_endpoints(listen), "connect": parse_endpoints(connect)}
    cfg = validate(
        ControlConfig,
        {
            "description": description,
            "vehicle": vehicle,
            "grounding": grounding,
            "rate_hz": rate_hz,
            "refresh_every": refresh_every,
            "safe_stop_after_s": safe_stop_after_s,
            "method": method,
            "seed": seed,
            "checkpoint_dir": checkpoint_dir,
            "lockstep": lockstep,
            "grounding_timeout_s": grounding_timeout_s,
            "max_steps": max_steps,
            "bus": validate(BusConfig, bus, "bus"),
        },
        "control run",
    )
    if not (grounding == "inproc" or grounding.startswith(("http://", "https://"))):
        raise ConfigError(
            f"--grounding {grounding!r} is invalid: use 'inproc' or a URL such as http://127.0.0.1:8000"
        )
    _setup_logging()
    stats = run_control(cfg)
    typer.echo(
        f"control: {stats['commands']} commands, {stats['grounded']} grounded frames, "
        f"{stats['grounding_errors']} grounding errors, {stats['safe_stops']} safe stops"
    )


def register(app: typer.Typer) -> None:
    """Add ``train`` and the ``control`` group to the top-level app."""
    app.command("train")(train)
    app.add_typer(control_app, name="control")
