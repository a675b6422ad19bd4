"""``phalanx operator``: command the formation's motion (per-robot sigmas and scale on op/K),
show the command in force, play a script, drive from the keyboard, and ``serve`` (the keeper
that ``phalanx up`` starts). The bodies over Zenoh are :mod:`phalanx.runtime.operator`."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.cli.options import NON_NEGATIVE, POSITIVE, Range, fail, run_guarded
from phalanx.operator.commands import ShapeMotion
from phalanx.runtime import operator as fleet_operator
from phalanx.runtime.operator import OperatorTarget

app = typer.Typer(
    help="Operator: command the formation's motion (per-robot sigmas and scale on op/K).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


@app.callback()
def _options(
    ctx: typer.Context,
    scenario: Annotated[
        Optional[Path],
        typer.Option(
            help=(
                "Scenario of the running fleet; optional: the verbs learn the fleet from world/shape, and refuse "
                "a scenario that does not match it."
            )
        ),
    ] = None,
    set_: Annotated[
        Optional[list[str]], typer.Option("--set", help="Scenario overrides, the same as the fleet's (repeatable).")
    ] = None,
    credentials: Annotated[
        Optional[Path],
        typer.Option(
            envvar="PHALANX_CREDENTIALS",
            help="The operator's credentials file, <run dir>/credentials/operator.json (serve: the keeper's, keeper.json).",
        ),
    ] = None,
    endpoint: Annotated[
        Optional[str], typer.Option(help="Router endpoint instead of the one in the credentials file.")
    ] = None,
    listen: Annotated[
        float, typer.Option(help="Seconds to listen for the command in force before changing it."), NON_NEGATIVE
    ] = 1.2,
) -> None:
    ctx.obj = OperatorTarget(scenario, list(set_ or []), credentials, endpoint, listen)


WaitOpt = Annotated[
    float, typer.Option("--wait", help="Seconds to wait for every robot to confirm the command."), NON_NEGATIVE
]
NoWaitOpt = Annotated[bool, typer.Option("--no-wait", help="Send and exit 0 without waiting for confirmations.")]
ClampOpt = Annotated[
    bool, typer.Option("--clamp", help="Cut a value beyond the fleet's \\[limits] down to them instead of refusing it.")
]


CredentialsHere = Annotated[
    Optional[Path],
    typer.Option(
        "--credentials",
        help="The operator's credentials file, here or before the verb (or PHALANX_CREDENTIALS).",
    ),
]
KeeperCredentialsHere = Annotated[
    Optional[Path],
    typer.Option(
        "--credentials",
        help="The keeper's credentials file, <run dir>/credentials/keeper.json, here or before the verb "
        "(it is bound to one session: a second keeper with it is refused).",
    ),
]
EndpointHere = Annotated[
    Optional[str],
    typer.Option("--endpoint", help="Router endpoint instead of the credentials file's, here or before the verb."),
]


def _target(ctx: typer.Context, credentials: Path | None, endpoint: str | None) -> OperatorTarget:
    """The fleet the verb commands: ``--credentials`` and ``--endpoint`` given after the verb win
    over those before it (the options work where people put them)."""
    given: OperatorTarget = ctx.obj
    return dataclasses.replace(
        given,
        credentials=credentials if credentials is not None else given.credentials,
        endpoint=endpoint if endpoint is not None else given.endpoint,
    )


def _finite(**values: float) -> None:
    """Refuse a non-finite argument before anything is opened."""
    for name, value in values.items():
        if not math.isfinite(value):
            fail(f"{name.upper()} = {value!r} is not a finite number; give a number")


def _change(
    target: OperatorTarget, edit: Callable[[ShapeMotion], ShapeMotion], wait_s: float, no_wait: bool, clamp: bool
) -> None:
    ok = True

    def go() -> None:
        nonlocal ok
        ok = fleet_operator.change(target, edit, wait_s=wait_s, no_wait=no_wait, clamp=clamp, echo=typer.echo)

    run_guarded(go)
    if not ok:
        raise typer.Exit(code=1)


@app.command()
def translate(
    ctx: typer.Context,
    vx: Annotated[float, typer.Argument(help="Centroid velocity x \\[m/s; shape frame].")],
    vy: Annotated[float, typer.Argument(help="Centroid velocity y \\[m/s; shape frame].")],
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    clamp: ClampOpt = False,
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Translate the formation at (VX, VY) in m/s, shape frame; rotation and scale stay."""
    _finite(vx=vx, vy=vy)
    _change(_target(ctx, credentials, endpoint), lambda m: m.translated(vx, vy), wait, no_wait, clamp)


@app.command()
def rotate(
    ctx: typer.Context,
    omega: Annotated[
        float, typer.Argument(help="Angular velocity about the centroid \\[deg/s], counter-clockwise positive.")
    ],
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    clamp: ClampOpt = False,
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Rotate the formation about its centroid at OMEGA deg/s; translation and scale stay."""
    _finite(omega=omega)
    _change(_target(ctx, credentials, endpoint), lambda m: m.rotated(math.radians(omega)), wait, no_wait, clamp)


@app.command()
def scale(
    ctx: typer.Context,
    factor: Annotated[float, typer.Argument(help="Target scale factor (1 = the desired shape's size)."), POSITIVE],
    over: Annotated[
        float,
        typer.Option(
            help="Ramp to FACTOR over this many seconds (0 = at once, which the limits refuse unless already there)."
        ),
        NON_NEGATIVE,
    ] = 5.0,
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    clamp: ClampOpt = False,
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Scale the formation to FACTOR over --over seconds; motion stays."""
    _finite(factor=factor, over=over)
    if factor <= 0:
        fail(f"FACTOR = {factor!r}; a scale factor must be greater than zero")
    _change(_target(ctx, credentials, endpoint), lambda m: m.scaling(m.scale, factor, over), wait, no_wait, clamp)


@app.command()
def stop(
    ctx: typer.Context,
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Stop translating and rotating (the scale stays)."""
    _change(_target(ctx, credentials, endpoint), lambda m: m.stopped(), wait, no_wait, True)


@app.command()
def status(
    ctx: typer.Context,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of lines.")] = False,
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Print the command in force, as the keeper republishes it, and what every robot reports."""

    def go() -> None:
        report = fleet_operator.fleet_status(_target(ctx, credentials, endpoint))
        if json_:
            typer.echo(json.dumps(report.to_json()))
            return
        for line in report.lines():
            typer.echo(line)

    run_guarded(go)


@app.command()
def play(
    ctx: typer.Context,
    script: Annotated[Path, typer.Argument(help="TOML file with \\[\\[script]] steps (at_s in seconds from now).")],
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Play a timed sequence of commands, starting from the command in force."""

    def go() -> None:
        steps = fleet_operator.load_script(script)
        n = fleet_operator.play(_target(ctx, credentials, endpoint), steps)
        typer.echo(f"played {n} changes from {script}")

    run_guarded(go)


@app.command()
def serve(
    ctx: typer.Context,
    period: Annotated[
        float, typer.Option(help="Republish the command in force every this many seconds."), Range(gt=0, le=1)
    ] = 0.5,
    play_scenario: Annotated[
        bool,
        typer.Option("--play-scenario/--no-play-scenario", help="Also play the scenario's \\[\\[script]] from start."),
    ] = False,
    duration: Annotated[
        Optional[float], typer.Option(help="Stop after this many seconds (default: until SIGINT/SIGTERM)."), POSITIVE
    ] = None,
    state: Annotated[
        Optional[Path],
        typer.Option(
            help="Keep the commands in force (and the script's progress) in this file; a restarted keeper restores them from it."
        ),
    ] = None,
    credentials: KeeperCredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Keep the command in force and republish it to every robot (late joiners get it within a
    second; the republish renews every robot's lease on it), as the keeper's own identity."""
    run_guarded(
        lambda: fleet_operator.serve_keeper(
            _target(ctx, credentials, endpoint),
            period_s=period,
            play_scenario=play_scenario,
            duration_s=duration,
            state=state,
        )
    )


@app.command()
def drive(
    ctx: typer.Context,
    clamp: Annotated[
        bool,
        typer.Option(
            "--clamp/--no-clamp", help="Cut keys that would go beyond the limits down to them (default) or ignore them."
        ),
    ] = True,
    credentials: CredentialsHere = None,
    endpoint: EndpointHere = None,
) -> None:
    """Keyboard teleop: arrows/wasd translate, q/e rotate, +/- scale, space stop, x quit (quitting stops the formation)."""
    run_guarded(
        lambda: fleet_operator.drive(
            _target(ctx, credentials, endpoint), clamp=clamp, echo=lambda line: typer.echo(line, err=True)
        )
    )
