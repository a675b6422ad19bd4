"""``phalanx export``: a recording written out for other tools (``--ros2``: a ROS 2 bag)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phalanx.cli.options import fail
from phalanx.errors import InputError


def export(
    source: Annotated[Path, typer.Argument(help="Phalanx recording (.mcap) to export; its later segments come along.")],
    ros2: Annotated[
        Path,
        typer.Option(
            "--ros2",
            help=(
                "Write a ROS 2 bag here (CDR, ros2msg schemas): OUT.mcap for one rosbag2 MCAP file, "
                "any other path for a rosbag2 directory that ros2 bag play takes."
            ),
        ),
    ],
    force: Annotated[bool, typer.Option(help="Replace the output if it exists.")] = False,
) -> None:
    """Export a recording for other tools: --ros2 writes a rosbag2 MCAP (docs/ROBOTS.md)."""
    try:
        from phalanx.ros2.bag import export_ros2  # start-up, and rosbags is only needed here
    except ImportError as exc:
        fail(f"--ros2 needs the robots extra ({exc.name} is missing); install it: pip install 'phalanx[robots]'")
    try:
        result = export_ros2(source, ros2, force=force)
    except InputError as exc:
        fail(str(exc))
    typer.echo(result.line())
