"""``phalanx logs ROLE [-f]``: a process's log in a run (``<run dir>/logs/ROLE.log``), like
``dora logs``; ``-f`` follows it while the fleet runs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import NON_NEGATIVE, run_guarded, stop_event


def logs(
    role: Annotated[str, typer.Argument(help="The process: router, world, operator, recorder, agent-K, view.")],
    follow: Annotated[
        bool, typer.Option("-f", "--follow", help="Keep printing what it writes until the fleet stops (or Ctrl-C).")
    ] = False,
    run_dir: Annotated[
        Optional[Path],
        typer.Option(help="The run directory (default: the one fleet running on this host, as phalanx ps lists it)."),
    ] = None,
    lines: Annotated[
        Optional[int], typer.Option("-n", "--lines", help="Print only the last N lines (without -f)."), NON_NEGATIVE
    ] = None,
) -> None:
    """Print a process's log of a run; -f follows it."""
    from phalanx.runtime import fleets  # start-up: only here

    def go() -> None:
        ups = fleets.running()
        path = fleets.log_file(role, run_dir, ups)
        if not follow:
            text = path.read_text(errors="replace").splitlines()
            for line in text if lines is None else text[len(text) - lines :]:
                typer.echo(line)
            return
        owner = next((f for f in ups if path.is_relative_to(f.run_dir)), None)
        stop = stop_event("logs")

        def keep_going() -> bool:
            return not stop.is_set() and (owner is None or fleets.alive(owner.pid))

        fleets.follow(path, typer.echo, keep_going=keep_going)

    run_guarded(go)
