"""``phalanx recover``: a crashed recording's complete records copied into a finished MCAP file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phalanx.cli.options import fail, path_not_option
from phalanx.errors import InputError


def recover(
    source: Annotated[
        Path,
        typer.Argument(help="MCAP file whose writer crashed (killed recorder or sim): no summary, maybe a torn tail."),
    ],
    out: Annotated[
        Path,
        typer.Argument(
            help="New MCAP file to write: finished and indexed, opens in any MCAP reader.", callback=path_not_option
        ),
    ],
    force: Annotated[bool, typer.Option(help="Replace OUT if it exists.")] = False,
) -> None:
    """Copy every complete record of a crashed recording into a finished MCAP file."""
    from phalanx.recording.recover import recover as recover_file  # start-up: only here

    if source.is_dir():
        fail(f"{source} is a directory; give the crashed recording in it (e.g. {source / 'run.mcap'})")
    if out.is_dir():
        fail(f"OUT {out} is a directory; give the new file's path (e.g. {out / 'recovered.mcap'})")
    if not out.parent.is_dir():
        fail(f"OUT {out}: its directory {out.parent} does not exist; create it or write elsewhere")
    try:
        result = recover_file(source, out, force=force)
    except InputError as exc:
        fail(str(exc))
    for line in result.problems:
        typer.echo(f"  {line}")
    typer.echo(result.line())
