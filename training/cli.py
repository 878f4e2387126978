"""``sgnav train`` (heavy imports happen inside the command).

The defaults of ``--method``, ``--seed`` and ``--preset`` are :class:`TrainConfig`'s; the options left at
None take their values from the preset, then the ``--config`` file (``training.ppo.config.build_config``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from control_client.cli import setup_logging
from services.errors import ConfigError
from training.ppo.config import TrainConfig

#: ``TrainConfig``'s field defaults: the options' defaults.
DEFAULTS = {name: field.default for name, field in TrainConfig.model_fields.items()}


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


def train(
    method: Annotated[str, typer.Option(help="sgnav | oracle | no_target | vision_only")] = DEFAULTS[
        "method"
    ],
    seed: Annotated[int, typer.Option(min=0, help="Random seed of the run")] = DEFAULTS["seed"],
    preset: Annotated[
        str, typer.Option(help="Budget preset: paper (9,000 episodes) | quick (shipped) | ci")
    ] = DEFAULTS["preset"],
    timesteps: Annotated[
        int | None, typer.Option(min=1, help="Budget in environment steps (overrides the preset)")
    ] = None,
    episodes: Annotated[
        int | None, typer.Option(min=1, help="Budget in episodes (overrides the preset)")
    ] = None,
    protocol: Annotated[
        str | None,
        typer.Option(
            help="Scene protocol of the training episodes: paper or randomised (default: the config "
            "file's env.protocol, else paper)"
        ),
    ] = None,
    n_envs: Annotated[int | None, typer.Option(min=1, help="Parallel environments")] = None,
    vec_env: Annotated[str | None, typer.Option(help="dummy (one process) | subproc")] = None,
    out: Annotated[Path | None, typer.Option(help="Where the final zips and run records go")] = None,
    runs_dir: Annotated[Path | None, typer.Option(help="TensorBoard logs and periodic checkpoints")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from the newest periodic checkpoint")] = False,
    continue_from: Annotated[
        Path | None,
        typer.Option(
            help="Directory of a finished run or set (its {method}_seed{seed}.zip and .json): start there "
            "and train on up to this run's larger budget (Adam restarts: shipped zips have no optimizer)"
        ),
    ] = None,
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
    ray: Annotated[
        bool,
        typer.Option(
            "--ray",
            help="With --all: every run a Ray task, on a local Ray instance (--parallel runs at a time) "
            "or on --ray-address (needs the ray extra of the package)",
        ),
    ] = False,
    ray_address: Annotated[
        str | None,
        typer.Option(
            help="With --all --ray (implies --ray): auto, ray://HOST:10001 or local "
            "(default: $RAY_ADDRESS if set, else local)"
        ),
    ] = None,
    ray_dashboard: Annotated[bool, typer.Option(help="Start Ray's dashboard with a local instance")] = False,
) -> None:
    """Train PPO policies (one method and seed, or --all) with perception in the loop."""
    from training.ppo.config import build_config
    from training.ppo.train import run_training

    base = _read_yaml(config)
    overrides = {
        "timesteps": timesteps,
        "episodes": episodes,
        "protocol": protocol,
        "n_envs": n_envs,
        "vec_env": vec_env,
        "out": out,
        "runs_dir": runs_dir,
        "eval_episodes_per_task": eval_episodes,
        "continue_from": continue_from,
    }
    cfg = build_config(
        preset, base, **overrides, method=None if all_ else method, seed=None if all_ else seed
    )
    if (ray or ray_address is not None) and not all_:
        raise ConfigError("--ray trains the whole set: use it with --all")
    setup_logging()
    if all_:
        from training.ppo.train_all import run_all

        settings = None
        if ray or ray_address is not None:
            from services.ray_cluster import RaySettings

            settings = RaySettings(address=ray_address, dashboard=ray_dashboard)
        manifest = run_all(preset, base, overrides, parallel=parallel, resume=resume, ray=settings)
        from training.ppo.train_all import manifest_table

        typer.echo(manifest_table(manifest))
        typer.echo(f"trained {len(manifest['checkpoints'])} checkpoints into {cfg.out}")
    else:
        record = run_training(cfg, resume=resume)
        typer.echo(
            f"{cfg.out / (cfg.run_name + '.zip')}: {record['timesteps']} steps, {record['episodes']} episodes"
        )


def register(app: typer.Typer) -> None:
    """Add ``train`` to the top-level app."""
    app.command("train")(train)
