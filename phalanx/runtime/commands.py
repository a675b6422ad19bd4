"""Command-line verbs of the distributed runtime, registered on the main typer app."""

import typer


def register(app: typer.Typer) -> None:
    """Add ``router``, ``world``, ``agent``, ``operator``, ``record`` and ``up`` to ``app``."""
