"""``phalanx examples``: the example scenarios shipped in the package, listed or copied out."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import fail, path_not_option
from phalanx.errors import InputError
from phalanx.scenario.examples import DEFAULT_EXAMPLE, copy_examples, example_names, example_summary


def examples(
    copy: Annotated[
        Optional[Path],
        typer.Option(
            help="Copy every example into this directory (created if missing) to edit.", callback=path_not_option
        ),
    ] = None,
) -> None:
    """List the example scenarios shipped with Phalanx (run one by name: `phalanx sim paper_office_motion`)."""
    if copy is not None:
        try:
            paths = copy_examples(copy)
        except InputError as exc:
            fail(str(exc))
        for path in paths:
            typer.echo(str(path))
        return
    for name in example_names():
        mark = " (default)" if name == DEFAULT_EXAMPLE else ""
        typer.echo(f"{name}{mark}: {example_summary(name)}")
