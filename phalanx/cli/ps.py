"""``phalanx ps``: the fleets ``phalanx up`` runs on this host, with every process's pid, state
and restarts (like ``dora list``)."""

from __future__ import annotations

import json

import typer

from phalanx.cli.options import JsonOpt


def ps(json_: JsonOpt = False) -> None:
    """List the fleets running on this host (phalanx up): their run directory, router port, and
    every process with its pid, state and restarts."""
    from phalanx.runtime.fleets import running  # start-up: only here

    fleets = running()
    if json_:
        typer.echo(json.dumps({"fleets": [f.to_json() for f in fleets]}))
        return
    if not fleets:
        typer.echo("no fleet running on this host")
        return
    for f in fleets:
        for line in f.lines():
            typer.echo(line)
