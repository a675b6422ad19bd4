"""``phalanx play RUN.mcap``: a recording replayed onto a live router (``ros2 bag play``), or one
robot re-run against its recorded inputs in lock step (``--lockstep``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import NON_NEGATIVE, POSITIVE, EndpointOpt, Range, fail, run_guarded, stop_event


def play(
    recording: Annotated[
        Path, typer.Argument(help="MCAP recording to play (`phalanx sim --scans` records the scans).")
    ],
    credentials: Annotated[
        Optional[Path],
        typer.Option(
            "--credentials",
            envvar="PHALANX_CREDENTIALS",
            help="The replay identity's credentials file, <run dir>/credentials/replay.json (not with --lockstep).",
        ),
    ] = None,
    endpoint: EndpointOpt = None,
    robot: Annotated[
        Optional[int],
        typer.Option(
            "--robot",
            help="Play only robot K's inputs (scan/K, op/K, world/meta, world/shape), once agent K has subscribed.",
        ),
        Range(ge=1),
    ] = None,
    rate: Annotated[
        float, typer.Option("--rate", help="Replay speed: 1 = as recorded, 10 = ten times faster."), POSITIVE
    ] = 1.0,
    wait: Annotated[
        float, typer.Option("--wait", help="With --robot: seconds to wait for agent K's subscription."), NON_NEGATIVE
    ] = 30.0,
    lockstep: Annotated[
        bool,
        typer.Option(
            "--lockstep",
            help="No router: re-run robot K (--robot) on simulated time against its recorded scans and operator "
            "commands, and compare its commands with the recorded ones (exit 1 if any differs).",
        ),
    ] = False,
) -> None:
    """Replay a recording's scans, commands and truth onto a live router, at 1x or faster."""
    if recording.is_dir():
        fail(f"{recording} is a directory; give the recording in it (e.g. {recording / 'run.mcap'})")
    if lockstep:
        if robot is None:
            fail("--lockstep re-runs one robot; give it with --robot K")
        run_guarded(lambda: _lockstep(recording, robot))
        return
    if credentials is None:
        fail("--credentials is required: the replay's, <run dir>/credentials/replay.json (or set PHALANX_CREDENTIALS)")
    from phalanx.runtime.play import play as play_recording  # start-up: each process loads only its own role's modules

    stop = stop_event("play")
    run_guarded(
        lambda: play_recording(
            recording, credentials, stop, endpoint=endpoint, robot=robot, rate=rate, wait_s=wait, out=typer.echo
        )
    )


def _lockstep(recording: Path, robot: int) -> None:
    from phalanx.sim.replay import EQUAL_M_S, load_samples, rerun_agent  # start-up: only here

    match, _ = rerun_agent(load_samples(recording, robot), robot)
    typer.echo(
        f"robot {robot}: {match.recorded} commands recorded, {match.rerun} re-run, {match.equal} equal "
        f"(seq and stamp exact, vx/vy within {EQUAL_M_S:g} m/s; largest difference {match.max_diff_m_s:.3g} m/s)"
    )
    if not match.all_equal:
        raise typer.Exit(code=1)
