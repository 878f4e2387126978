"""Placeholder: commands of this module are registered here by its owner."""

import typer


def register(app: typer.Typer) -> None:
    """Add this module's commands to ``app``."""
