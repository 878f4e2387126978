"""The one ``sgnav`` command.

Each package contributes its commands through a ``register(group)`` function in a light module;
heavy libraries (torch, stable-baselines3, transformers, zenoh) are imported inside the commands,
so that ``sgnav --help`` stays instant.
"""

from __future__ import annotations

import importlib
import sys

import typer

from services.errors import SGNavError

#: (group, module) pairs: the module's ``register(typer_app)`` adds its commands to that group
#: (``None``: the top level).
REGISTRARS: tuple[tuple[str | None, str], ...] = (
    ("sim", "sim_service.snapshot_cli"),
    ("sim", "sim_service.service_cli"),
    ("ground", "grounding_service.cli"),
    ("ground", "grounding_service.stream_cli"),
    ("models", "grounding_service.models_cli"),
    ("models", "training.lite.train_cli"),
    (None, "grounding_service.server_cli"),
    (None, "control_client.cli"),
    (None, "training.cli"),
    (None, "sgnav.demo_cli"),
    (None, "sgnav.evaluation.cli"),
    (None, "sgnav.view_cli"),
)

GROUP_HELP = {
    "sim": "Harbour simulator: snapshots, and the simulator service on the Zenoh bus.",
    "ground": "Ground a description in an image: target box and z_t (sub-command: stream).",
    "models": "Model weights: download the hf backend's models, train the lite backend's crop model.",
}


def build_app() -> typer.Typer:
    """The whole CLI, with every package's commands registered."""
    app = typer.Typer(
        name="sgnav",
        help="SGNav: tell an autonomous surface vehicle which target to approach, in words.",
        no_args_is_help=True,
        pretty_exceptions_enable=False,
        add_completion=False,
    )
    groups: dict[str, typer.Typer] = {}
    for group_name, module_name in REGISTRARS:
        target = app
        if group_name is not None:
            if group_name not in groups:
                groups[group_name] = typer.Typer(
                    help=GROUP_HELP[group_name], no_args_is_help=group_name != "ground"
                )
            target = groups[group_name]
        importlib.import_module(module_name).register(target)
    for group_name, group in groups.items():
        app.add_typer(group, name=group_name)
    return app


def main(argv: list[str] | None = None) -> None:
    """Entry point: run the CLI and turn project errors into one-line messages, exit code 2."""
    import click

    app = build_app()
    try:
        app(args=argv, standalone_mode=False)
    except SGNavError as error:
        typer.secho(f"error: {error}", err=True, fg=typer.colors.RED)
        sys.exit(2)
    # typer >= 0.29 raises its own (vendored) click exceptions, not click's: catch both families.
    except (click.exceptions.Abort, typer.Abort):
        typer.secho("aborted", err=True)
        sys.exit(130)
    except (click.exceptions.ClickException, typer.TyperException) as error:
        error.show()  # type: ignore[union-attr]
        sys.exit(error.exit_code)
    except (click.exceptions.Exit, typer.Exit) as exit_:
        sys.exit(exit_.exit_code)


if __name__ == "__main__":
    main()
