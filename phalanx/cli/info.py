"""``phalanx info``: what a recording holds (channels, message counts, rates, time span,
segments, whether it was recovered), like ``ros2 bag info``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from phalanx.cli.options import JsonOpt, fail, run_guarded


def info(
    recording: Annotated[
        Path, typer.Argument(help="MCAP recording (its later segments, run.001.mcap ..., are counted too).")
    ],
    json_: JsonOpt = False,
) -> None:
    """Show a recording's channels, message counts, rates, time span, segments and whether it was recovered."""
    from phalanx.recording.info import recording_info  # start-up: only the verbs that read recordings

    if recording.is_dir():
        fail(f"{recording} is a directory; give the recording in it (e.g. {recording / 'run.mcap'})")

    def go() -> None:
        found = recording_info(recording)
        if json_:
            typer.echo(json.dumps(found.to_json()))
            return
        for line in found.lines():
            typer.echo(line)

    run_guarded(go)
