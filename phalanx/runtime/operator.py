"""``phalanx operator``: the operator's verbs over Zenoh, and the keeper process.

- ``phalanx operator serve`` (the *keeper*, started by ``phalanx up``) hosts
  :class:`phalanx.operator.keeper.CommandKeeper` (and, with ``--play-scenario``, the scenario's
  script as a :class:`~phalanx.operator.keeper.ScriptPlayer`) on wall time.
- The one-shot verbs (``translate``, ``rotate``, ``scale``, ``stop``, ``play``, ``drive``)
  learn the running fleet (robots, shape, limits) from ``world/shape`` and the command in
  force from the keeper, refuse a value beyond the limits (exit 2, or cut it down with
  ``--clamp``), publish every robot its new command with a newer ``seq``, and wait (``--wait``,
  default 3 s; ``--no-wait``) until every robot's telemetry reports that seq in force: exit 0,
  else exit 1 naming each robot that did not and why (:mod:`phalanx.operator.confirm`).
  ``--scenario`` is optional; given, it must describe the running fleet.
- ``status`` prints the command in force and what every robot reports.
"""

from __future__ import annotations

import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, NoReturn, Optional

import msgspec
import typer
import zenoh

from phalanx.clock import WallClock
from phalanx.core.motion import scale_ramp
from phalanx.errors import InputError
from phalanx.loop import run_loops
from phalanx.operator.commands import OperatorModel, ScriptTimeline, ShapeMotion, within_limits
from phalanx.operator.confirm import FleetWatch
from phalanx.operator.keeper import CommandKeeper, OperatorLink, ScriptPlayer, describe
from phalanx.operator.teleop import Teleop, run_terminal
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.runtime.session import OPERATOR, load_credentials, open_client
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario.load import load_scenario
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.schema import ScriptStep
from phalanx.wire import keys as wire_keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import OperatorCommand

SHAPE_WAIT_S = 2.5
"""How long a verb listens for the fleet's shape (the world publishes it every second) [s]."""

log = logging.getLogger("phalanx.operator")


@dataclass
class _Ctx:
    scenario_path: Optional[Path]
    overrides: list[str]
    credentials: Optional[Path]
    endpoint: Optional[str]
    listen_s: float

    @property
    def explicit(self) -> bool:
        """Whether the user named a scenario (or overrides) rather than asking the fleet."""
        return self.scenario_path is not None or bool(self.overrides)

    def model(self) -> OperatorModel:
        """The operator's model of the scenario named (only its shape, graph and limits)."""
        return OperatorModel(load_scenario(self.scenario_path, self.overrides))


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
            envvar="PHALANX_CREDENTIALS", help="The operator's credentials file, <run dir>/credentials/operator.json."
        ),
    ] = None,
    endpoint: Annotated[
        Optional[str], typer.Option(help="Router endpoint instead of the one in the credentials file.")
    ] = None,
    listen: Annotated[float, typer.Option(help="Seconds to listen for the command in force before changing it.")] = 1.2,
) -> None:
    ctx.obj = _Ctx(scenario, list(set_ or []), credentials, endpoint, listen)


def fail(message: str, code: int = 2) -> NoReturn:
    """Print an error and exit with ``code`` (2: bad input), no traceback."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


WaitOpt = Annotated[float, typer.Option("--wait", help="Seconds to wait for every robot to confirm the command.")]
NoWaitOpt = Annotated[bool, typer.Option("--no-wait", help="Send and exit 0 without waiting for confirmations.")]
ClampOpt = Annotated[
    bool, typer.Option("--clamp", help="Cut a value beyond the fleet's [limits] down to them instead of refusing it.")
]


@dataclass
class Session:
    """What a verb body works with: the fleet's model, the keeper, the fleet watch, the clock."""

    model: OperatorModel
    keeper: CommandKeeper
    watch: FleetWatch
    clock: WallClock


def _finite(**values: float) -> None:
    """Refuse a non-finite argument before anything is opened."""
    for name, value in values.items():
        if not math.isfinite(value):
            fail(f"{name.upper()} = {value!r} is not a finite number; give a number")


def _with_fleet(
    ctx: typer.Context, body: Callable[[Session], None], *, period_s: float | None = None, from_fleet: bool = True
) -> None:
    """Open the operator's session, learn the fleet, and run ``body`` with a keeper that hears
    ``op/*`` (and republishes every ``period_s`` when hosted as a loop).

    ``from_fleet``: learn robots, shape and limits from ``world/shape`` (a scenario given must
    match them); else (the keeper ``serve``) use the scenario given or the default one.
    """
    c: _Ctx = ctx.obj
    if c.credentials is None:
        fail("--credentials (or PHALANX_CREDENTIALS) is required: the operator's file in the run directory")
    try:
        creds = load_credentials(c.credentials)
        if creds.user != OPERATOR:
            fail(
                f"{c.credentials} holds the credentials of {creds.user!r}, which may not command the fleet; "
                "use <run dir>/credentials/operator.json"
            )
        named = c.model() if (c.explicit or not from_fleet) else None
        with open_client(c.credentials, c.endpoint, connect_timeout_ms=5000) as session:
            with ZenohTransport(session) as transport:
                clock = WallClock()
                watch = FleetWatch(transport, creds.fleet)
                model = named
                if from_fleet:
                    shape = watch.wait_for_shape(max(c.listen_s, SHAPE_WAIT_S))
                    if shape is None and named is None:
                        fail(
                            f"heard no fleet shape on world/shape within {max(c.listen_s, SHAPE_WAIT_S):g} s: is the "
                            f"fleet {creds.fleet!r} running (phalanx up)? Or name it with --scenario",
                            1,
                        )
                    if shape is not None:
                        running = OperatorModel.from_fleet_shape(shape)
                        if named is not None and (why := named.mismatch(running)) is not None:
                            fail(
                                f"--scenario {c.scenario_path or '(default)'} does not match the running fleet: it has "
                                f"{why}; drop --scenario to use the running fleet's own"
                            )
                        model = running
                if model is None:
                    fail("no fleet to command: name it with --scenario, or start it (phalanx up)", 1)
                keeper = CommandKeeper(model, transport, clock, period_s=period_s, listen_s=c.listen_s)
                try:
                    body(Session(model, keeper, watch, clock))
                finally:
                    time.sleep(0.1)  # let the last puts leave before the session closes
    except InputError as exc:
        fail(str(exc))
    except zenoh.ZError as exc:
        fail(f"cannot open the operator's session ({exc}); is the router running?", 1)


def send_confirmed(
    s: Session,
    motion: ShapeMotion,
    *,
    wait_s: float,
    no_wait: bool,
    clamp: bool,
    from_scale: float | None = None,
    echo: Callable[[str], None] = typer.echo,
) -> bool:
    """Check ``motion`` against the fleet's limits, send it, and wait for every robot to confirm.

    Raises ``InputError`` (a limit, or a non-finite value) before anything is sent. Returns
    whether every robot confirmed (always True with ``no_wait``).
    """
    motion = within_limits(motion, s.model.limits, clamp=clamp, from_scale=from_scale)
    baseline, clamped = s.watch.baseline(), s.watch.clamped_counts()
    seq = s.keeper.link.send(motion)
    echo(f"sent seq={seq}: {describe(motion)}")
    if no_wait:
        return True
    outcome = s.watch.confirm(seq, s.model.robot_ids, baseline, clamped, wait_s)
    for line in outcome.lines():
        echo(line)
    return outcome.ok


def _change(
    ctx: typer.Context, change: Callable[[ShapeMotion], ShapeMotion], wait_s: float, no_wait: bool, clamp: bool
) -> None:
    ok = True

    def body(s: Session) -> None:
        nonlocal ok
        current = s.keeper.link.wait_for_state(ctx.obj.listen_s)
        if current is None:
            log.info("operator heard no command in force; starting from stop at scale 1")
            current = ShapeMotion()
        ok = send_confirmed(s, change(current), wait_s=wait_s, no_wait=no_wait, clamp=clamp, from_scale=current.scale)

    _with_fleet(ctx, body)
    if not ok:
        raise typer.Exit(code=1)


@app.command()
def translate(
    ctx: typer.Context,
    vx: Annotated[float, typer.Argument(help="Centroid velocity x [m/s; shape frame].")],
    vy: Annotated[float, typer.Argument(help="Centroid velocity y [m/s; shape frame].")],
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    clamp: ClampOpt = False,
) -> None:
    """Translate the formation at (VX, VY) in m/s, shape frame; rotation and scale stay."""
    _finite(vx=vx, vy=vy)
    _change(ctx, lambda m: m.translated(vx, vy), wait, no_wait, clamp)


@app.command()
def rotate(
    ctx: typer.Context,
    omega: Annotated[
        float, typer.Argument(help="Angular velocity about the centroid [deg/s], counter-clockwise positive.")
    ],
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    clamp: ClampOpt = False,
) -> None:
    """Rotate the formation about its centroid at OMEGA deg/s; translation and scale stay."""
    _finite(omega=omega)
    _change(ctx, lambda m: m.rotated(math.radians(omega)), wait, no_wait, clamp)


@app.command()
def scale(
    ctx: typer.Context,
    factor: Annotated[float, typer.Argument(help="Target scale factor (1 = the desired shape's size).")],
    over: Annotated[
        float,
        typer.Option(
            help="Ramp to FACTOR over this many seconds (0 = at once, which the limits refuse unless already there)."
        ),
    ] = 5.0,
    wait: WaitOpt = 3.0,
    no_wait: NoWaitOpt = False,
    clamp: ClampOpt = False,
) -> None:
    """Scale the formation to FACTOR over --over seconds; motion stays."""
    _finite(factor=factor, over=over)
    if factor <= 0:
        fail(f"FACTOR = {factor!r}; a scale factor must be greater than zero")
    _change(ctx, lambda m: m.scaling(m.scale, factor, over), wait, no_wait, clamp)


@app.command()
def stop(ctx: typer.Context, wait: WaitOpt = 3.0, no_wait: NoWaitOpt = False) -> None:
    """Stop translating and rotating (the scale stays)."""
    _change(ctx, lambda m: m.stopped(), wait, no_wait, True)


@app.command()
def status(
    ctx: typer.Context,
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of lines.")] = False,
) -> None:
    """Print the command in force, as the keeper republishes it, and what every robot reports."""

    def body(s: Session) -> None:
        motion = s.keeper.link.wait_for_state(max(ctx.obj.listen_s, 1.2))
        held = s.keeper.in_force()
        heard = s.watch.heard()
        now = s.watch.now()

        def robot_row(r: int) -> dict:
            cmd, h = held.get(r), heard.get(r)
            row: dict[str, object] = {
                "sent_seq": None if cmd is None else cmd.seq,
                "label": None if cmd is None else cmd.label,
                "scale": None if cmd is None else cmd.scale,
            }
            if h is None:
                row.update(robot_seq=None, state="not running", last_heard_s=None)
            else:
                t = h.telemetry
                row.update(
                    robot_seq=t.operator_seq,
                    state=t.operator_state,
                    last_heard_s=round(now - h.at, 2),
                    refused=dict(t.operator_refused),
                    clamped=t.operator_clamped,
                )
            row["confirmed"] = cmd is not None and h is not None and h.telemetry.operator_seq == cmd.seq
            return row

        rows = {r: robot_row(r) for r in s.model.robot_ids}
        if json_:
            typer.echo(
                json.dumps(
                    {
                        "robots": {str(r): row for r, row in rows.items()},
                        "in_force": None
                        if motion is None
                        else {
                            "vx_m_s": motion.vx,
                            "vy_m_s": motion.vy,
                            "omega_deg_s": math.degrees(motion.omega),
                            "scale": motion.scale,
                            "scale_target": motion.scale_target,
                            "scale_rate": motion.scale_rate,
                            "label": motion.label,
                        },
                    }
                )
            )
            return
        for r, row in rows.items():
            mark = "confirmed" if row["confirmed"] else "NOT confirmed"
            typer.echo(
                f"robot {r}: sent seq={row['sent_seq']} label={row['label']!r} robot seq={row['robot_seq']} "
                f"state={row['state']} {mark}"
            )
        typer.echo(f"in force: {describe(motion)}")

    _with_fleet(ctx, body)


def load_script(path: Path) -> list[ScriptStep]:
    """Script steps from a TOML file with ``[[script]]`` entries (a scenario file works too)."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"cannot read script {path}: {exc.strerror}; check the path") from None
    steps = parse_scenario_file(text, str(path)).script
    if not steps:
        raise InputError(
            f'{path} has no [[script]] steps; add e.g. [[script]] action = "translate" at_s = 0 vx_m_s = 0.1 vy_m_s = 0'
        )
    return steps


def play_script(
    link: OperatorLink,
    steps: list[ScriptStep],
    stop_event: threading.Event,
    clock: WallClock,
    *,
    start_after_s: float = 0.0,
) -> int:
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

    def body(s: Session) -> None:
        s.keeper.link.wait_for_state(ctx.obj.listen_s)
        timeline = ScriptTimeline(steps, initial=s.keeper.link.current() or ShapeMotion())
        for t in timeline.change_times():
            within_limits(timeline.motion_at(t), s.model.limits)  # refuse the whole script before it starts
        n = play_script(s.keeper.link, steps, stop_event, s.clock)
        typer.echo(f"played {n} changes from {script}")

    _with_fleet(ctx, body)


@app.command()
def serve(
    ctx: typer.Context,
    period: Annotated[float, typer.Option(help="Republish the command in force every this many seconds.")] = 0.5,
    play_scenario: Annotated[
        bool, typer.Option("--play-scenario/--no-play-scenario", help="Also play the scenario's [[script]] from start.")
    ] = False,
    duration: Annotated[
        Optional[float], typer.Option(help="Stop after this many seconds (default: until SIGINT/SIGTERM).")
    ] = None,
    state: Annotated[
        Optional[Path],
        typer.Option(
            help="Keep the commands in force (and the script's progress) in this file; a restarted keeper restores them from it."
        ),
    ] = None,
) -> None:
    """Keep the command in force and republish it to every robot (late joiners get it within a
    second; the republish renews every robot's lease on it)."""
    if period <= 0 or period > 1.0:
        fail(f"--period {period!r} s; pick a period in (0, 1] s so late joiners get the command within a second")
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator")

    def body(s: Session) -> None:
        keeper, clock = s.keeper, s.clock
        loops: list = [keeper]
        scn = load_scenario(ctx.obj.scenario_path, ctx.obj.overrides)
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
        run_loops(
            loops,
            clock.timebase,
            stop=stop_event,
            until=until,
            on_error=lambda loop, exc: log.error("operator %s failed: %s", type(loop).__name__, exc),
        )
        log.info("operator keeper stopped republished=%d dropped=%d", s.keeper.republished, s.keeper.dropped)

    _with_fleet(ctx, body, period_s=period, from_fleet=False)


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
def drive(
    ctx: typer.Context,
    clamp: Annotated[
        bool,
        typer.Option(
            "--clamp/--no-clamp", help="Cut keys that would go beyond the limits down to them (default) or ignore them."
        ),
    ] = True,
) -> None:
    """Keyboard teleop: arrows/wasd translate, q/e rotate, +/- scale, space stop, x quit (quitting stops the formation)."""

    def body(s: Session) -> None:
        current = s.keeper.link.wait_for_state(ctx.obj.listen_s) or ShapeMotion()
        lim = s.model.limits
        teleop = Teleop(
            current,
            max_speed=lim.max_speed_m_s,
            max_rotate_deg=lim.max_rotation_deg_s,
            min_scale=lim.min_scale,
            max_scale=lim.max_scale,
            max_scale_rate=lim.max_scale_rate,
        )

        teleop_scale = [current.scale]

        def send(m: ShapeMotion) -> None:
            try:
                s.keeper.link.send(within_limits(m, lim, clamp=clamp, from_scale=teleop_scale[0]))
                teleop_scale[0] = m.scale
            except InputError as exc:
                log.warning("drive: key ignored: %s", exc)

        run_terminal(teleop, send)
        if s.keeper.link.last_seq is not None:
            for line in s.watch.confirm(s.keeper.link.last_seq, s.model.robot_ids, {}, {}, 3.0).lines():
                typer.echo(line, err=True)

    _with_fleet(ctx, body)
