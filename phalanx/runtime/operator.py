"""``phalanx operator``: the operator's verbs over Zenoh, and the keeper process.

- ``phalanx operator serve`` (the *keeper*, started by ``phalanx up``) hosts
  :class:`phalanx.operator.keeper.CommandKeeper` (and, with ``--play-scenario``, the scenario's
  script as a :class:`~phalanx.operator.keeper.ScriptPlayer`) on wall time.
- The one-shot verbs (``translate``, ``rotate``, ``scale``, ``stop``, ``play``, ``drive``)
  listen briefly to learn the command in force, change it, and publish every robot its new
  command with a larger ``seq``.
- ``status`` prints the command in force.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Callable, Optional

import msgspec
import typer
import zenoh

from phalanx.clock import WallClock
from phalanx.core.motion import scale_ramp
from phalanx.errors import InputError
from phalanx.loop import run_loops
from phalanx.operator.commands import ShapeMotion
from phalanx.operator.keeper import CommandKeeper, OperatorLink, ScriptPlayer, describe, keeper_for
from phalanx.operator.teleop import Teleop, run_terminal
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario import Scenario, ScriptStep, load_scenario, parse_scenario_file
from phalanx.wire import keys as wire_keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import OperatorCommand
from phalanx.wire.session import open_client

log = logging.getLogger("phalanx.operator")


@dataclass
class _Ctx:
    scenario_path: Optional[Path]
    overrides: list[str]
    credentials: Optional[Path]
    endpoint: Optional[str]
    listen_s: float

    def scenario(self) -> Scenario:
        return load_scenario(self.scenario_path, self.overrides)


app = typer.Typer(help="Operator: command the formation's motion (per-robot sigmas and scale on op/K).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  context_settings={"help_option_names": ["-h", "--help"]})


@app.callback()
def _options(
    ctx: typer.Context,
    scenario: Annotated[Optional[Path], typer.Option(help="Scenario file of the running fleet (its desired shape and graph).")] = None,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="Scenario overrides, the same as the fleet's (repeatable).")] = None,
    credentials: Annotated[Optional[Path], typer.Option(envvar="PHALANX_CREDENTIALS", help="The operator's credentials file, <run dir>/credentials/operator.json.")] = None,
    endpoint: Annotated[Optional[str], typer.Option(help="Router endpoint instead of the one in the credentials file.")] = None,
    listen: Annotated[float, typer.Option(help="Seconds to listen for the command in force before changing it.")] = 1.2,
) -> None:
    ctx.obj = _Ctx(scenario, list(set_ or []), credentials, endpoint, listen)


def fail(message: str, code: int = 2) -> None:
    """Print an error and exit with ``code`` (2: bad input), no traceback."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


def _with_keeper(ctx: typer.Context, body: Callable[[Scenario, CommandKeeper, WallClock], None], *,
                 period_s: float | None = None) -> None:
    """Open the operator's session and run ``body(scenario, keeper, clock)`` with a keeper that
    hears ``op/*`` (and republishes every ``period_s`` when hosted as a loop)."""
    c: _Ctx = ctx.obj
    if c.credentials is None:
        fail("--credentials (or PHALANX_CREDENTIALS) is required: the operator's file in the run directory")
    try:
        scn = c.scenario()
        with open_client(c.credentials, c.endpoint, connect_timeout_ms=5000) as session:
            with ZenohTransport(session) as transport:
                clock = WallClock()
                keeper = keeper_for(scn, transport, clock, period_s=period_s, listen_s=c.listen_s)
                try:
                    body(scn, keeper, clock)
                finally:
                    time.sleep(0.1)  # let the last puts leave before the session closes
    except InputError as exc:
        fail(str(exc))
    except zenoh.ZError as exc:
        fail(f"cannot open the operator's session ({exc}); is the router running?", 1)


def _change(ctx: typer.Context, change: Callable[[ShapeMotion], ShapeMotion]) -> None:
    def body(scn: Scenario, keeper: CommandKeeper, clock: WallClock) -> None:
        current = keeper.link.wait_for_state(ctx.obj.listen_s)
        if current is None:
            log.info("operator heard no command in force; starting from stop at scale 1")
            current = ShapeMotion()
        new = change(current)
        seq = keeper.link.send(new)
        typer.echo(f"sent seq={seq}: {describe(new)}")

    _with_keeper(ctx, body)


@app.command()
def translate(
    ctx: typer.Context,
    vx: Annotated[float, typer.Argument(help="Centroid velocity x [m/s; shape frame].")],
    vy: Annotated[float, typer.Argument(help="Centroid velocity y [m/s; shape frame].")],
) -> None:
    """Translate the formation at (VX, VY) in m/s, shape frame; rotation and scale stay."""
    _change(ctx, lambda m: m.translated(vx, vy))


@app.command()
def rotate(
    ctx: typer.Context,
    omega: Annotated[float, typer.Argument(help="Angular velocity about the centroid [deg/s], counter-clockwise positive.")],
) -> None:
    """Rotate the formation about its centroid at OMEGA deg/s; translation and scale stay."""
    _change(ctx, lambda m: m.rotated(math.radians(omega)))


@app.command()
def scale(
    ctx: typer.Context,
    factor: Annotated[float, typer.Argument(help="Target scale factor (1 = the desired shape's size).")],
    over: Annotated[float, typer.Option(help="Ramp to FACTOR over this many seconds (0 = at once).")] = 5.0,
) -> None:
    """Scale the formation to FACTOR over --over seconds; motion stays."""
    _change(ctx, lambda m: m.scaling(m.scale, factor, over))


@app.command()
def stop(ctx: typer.Context) -> None:
    """Stop translating and rotating (the scale stays)."""
    _change(ctx, lambda m: m.stopped())


@app.command()
def status(
    ctx: typer.Context,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of lines.")] = False,
) -> None:
    """Print the command in force, as the keeper republishes it."""
    def body(scn: Scenario, keeper: CommandKeeper, clock: WallClock) -> None:
        motion = keeper.link.wait_for_state(max(ctx.obj.listen_s, 1.2))
        held = keeper.in_force()
        if json_:
            typer.echo(json.dumps({
                "robots": {str(r): {"seq": c.seq, "label": c.label, "scale": c.scale} for r, c in sorted(held.items())},
                "in_force": None if motion is None else {
                    "vx_m_s": motion.vx, "vy_m_s": motion.vy, "omega_deg_s": math.degrees(motion.omega),
                    "scale": motion.scale, "scale_target": motion.scale_target, "scale_rate": motion.scale_rate,
                    "label": motion.label},
            }))
            return
        for robot in sorted(held):
            cmd = held[robot]
            typer.echo(f"robot {robot}: seq={cmd.seq} label={cmd.label!r} scale={cmd.scale:g}")
        typer.echo(f"in force: {describe(motion)}")

    _with_keeper(ctx, body)


def load_script(path: Path) -> list[ScriptStep]:
    """Script steps from a TOML file with ``[[script]]`` entries (a scenario file works too)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"cannot read script {path}: {exc.strerror}; check the path") from None
    steps = parse_scenario_file(text, str(path)).script
    if not steps:
        raise InputError(f"{path} has no [[script]] steps; add e.g. [[script]] action = \"translate\" at_s = 0 "
                         "vx_m_s = 0.1 vy_m_s = 0")
    return steps


def play_script(link: OperatorLink, steps: list[ScriptStep], stop_event: threading.Event, clock: WallClock,
                *, start_after_s: float = 0.0) -> int:
    """Publish each change of a timed script at its time [s since start]; returns changes sent."""
    player = ScriptPlayer(link, steps, clock, start_after_s=start_after_s)
    run_loops([player], clock.timebase, stop=stop_event)
    return player.sent


@app.command()
def play(
    ctx: typer.Context,
    script: Annotated[Path, typer.Argument(help="TOML file with [[script]] steps (at_s in seconds from now).")],
) -> None:
    """Play a timed sequence of commands, starting from the command in force."""
    try:
        steps = load_script(script)
    except InputError as exc:
        fail(str(exc))
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator play")

    def body(scn: Scenario, keeper: CommandKeeper, clock: WallClock) -> None:
        keeper.link.wait_for_state(ctx.obj.listen_s)
        n = play_script(keeper.link, steps, stop_event, clock)
        typer.echo(f"played {n} changes from {script}")

    _with_keeper(ctx, body)


@app.command()
def serve(
    ctx: typer.Context,
    period: Annotated[float, typer.Option(help="Republish the command in force every this many seconds.")] = 0.5,
    play_scenario: Annotated[bool, typer.Option("--play-scenario/--no-play-scenario", help="Also play the scenario's [[script]] from start.")] = False,
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds (default: until SIGINT/SIGTERM).")] = None,
    state: Annotated[Optional[Path], typer.Option(help="Keep the commands in force (and the script's progress) in this file; a restarted keeper restores them from it.")] = None,
) -> None:
    """Keep the command in force and republish it to every robot (late joiners get it within a second)."""
    if period <= 0 or period > 1.0:
        fail(f"--period {period!r} s; pick a period in (0, 1] s so late joiners get the command within a second")
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator")

    def body(scn: Scenario, keeper: CommandKeeper, clock: WallClock) -> None:
        loops: list = [keeper]
        saved = KeeperState(state, keeper, clock) if state is not None else None
        restored = saved.restore() if saved is not None else None
        if play_scenario and scn.script:
            player = ScriptPlayer(keeper.link, scn.script, clock, start_after_s=ctx.obj.listen_s)
            if saved is not None:
                saved.resume_script(player, restored)
            loops.append(player)
        if saved is not None:
            loops.append(saved)
        until = None if duration is None else clock.timebase.now() + duration
        run_loops(loops, clock.timebase, stop=stop_event, until=until,
                  on_error=lambda loop, exc: log.error("operator %s failed: %s", type(loop).__name__, exc))
        log.info("operator keeper stopped republished=%d dropped=%d", keeper.republished, keeper.dropped)

    _with_keeper(ctx, body, period_s=period)


class KeeperState:
    """A loop that saves the keeper's commands in force (and when the script started) to a file,
    atomically, every ``period_s`` [s]; :meth:`restore` loads them into a new keeper.

    After a keeper's crash nobody republishes ``op/*``: a new keeper that only listened would
    hear nothing and put a stop in force. With its state file it restores the commands in force
    instead (the same ``seq``: agents that hold them ignore the republication), and a script
    player resumes at the change it had reached.
    """

    priority = 2
    reactive = False

    def __init__(self, path: Path, keeper: CommandKeeper, clock: WallClock, period_s: float = 0.5):
        self.path = Path(path)
        self.keeper = keeper
        self.clock = clock
        self.period_s = period_s
        self.script_t0_epoch: float | None = None
        self._next = clock.now()
        self._last = ""

    def restore(self) -> dict | None:
        """Load the file into the keeper (if there is one); returns its content."""
        try:
            data = json.loads(self.path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("operator state unreadable path=%s error=%s; starting afresh", self.path, exc)
            return None
        n = 0
        for c in data.get("commands", []):
            try:
                cmd = msgspec.convert(c, OperatorCommand)
            except msgspec.ValidationError:
                continue
            self.keeper.receive(wire_keys.op(self.keeper.fleet, cmd.robot), encode(cmd))
            n += 1
        log.info("operator restored commands=%d from=%s", n, self.path)
        return data

    def resume_script(self, player: ScriptPlayer, restored: dict | None) -> None:
        """Resume ``player`` where the saved script was: same origin, changes already sent skipped."""
        t0 = None if restored is None else restored.get("script_t0_epoch")
        if t0 is None:
            self.script_t0_epoch = time.time() + (player._t0 - self.clock.now())
            return
        self.script_t0_epoch = float(t0)
        player._t0 = self.clock.now() - (time.time() - float(t0))
        elapsed = self.clock.now() - player._t0
        player.sent = sum(1 for t in player._times if t <= elapsed)
        log.info("operator script resumed at_s=%.1f changes_done=%d", elapsed, player.sent)

    def save(self) -> None:
        now = self.clock.now()
        with self.keeper._lock:
            held = list(self.keeper._held.values())
        cmds = []
        for h in held:
            cmd = h.cmd
            if cmd.scale_rate != 0.0:
                scale, _ = scale_ramp(cmd.scale, cmd.scale_target, cmd.scale_rate, now - h.since)
                cmd = msgspec.structs.replace(cmd, scale=scale)
            cmds.append(msgspec.to_builtins(cmd))
        text = json.dumps({"commands": cmds, "script_t0_epoch": self.script_t0_epoch}, default=str)
        if text == self._last:
            return
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:
            tmp.write_text(text)
            os.replace(tmp, self.path)
            self._last = text
        except OSError as exc:
            log.warning("operator state not saved path=%s error=%s", self.path, exc)

    def next_wake(self) -> float:
        return self._next

    def wake(self) -> None:
        self.save()
        self._next = self.clock.now() + self.period_s


@app.command()
def drive(ctx: typer.Context) -> None:
    """Keyboard teleop: arrows/wasd translate, q/e rotate, +/- scale, space stop, x quit."""
    def body(scn: Scenario, keeper: CommandKeeper, clock: WallClock) -> None:
        current = keeper.link.wait_for_state(ctx.obj.listen_s) or ShapeMotion()
        run_terminal(Teleop(current), keeper.link.send)

    _with_keeper(ctx, body)
