"""``phalanx operator``: the operator's verbs, and the keeper that holds the command in force.

The only operator traffic is ``op/K``: each robot gets its own :class:`OperatorCommand`. The
state lives on the wire:

- ``phalanx operator serve`` (the *keeper*, started by ``phalanx up``) subscribes ``op/*``,
  keeps the newest command of every robot (largest ``seq``) and republishes it every
  ``--period`` seconds (default 0.5 s), so an agent that starts late or restarts gets the
  command in force within a second without hearing from any other agent. A republished
  command keeps its ``seq`` (agents ignore it) but carries the scale reached so far, so a late
  joiner starts a scale ramp where the others are.
- The one-shot verbs (``translate``, ``rotate``, ``scale``, ``stop``, ``play``, ``drive``)
  listen briefly to learn the command in force (the shape motion is recovered exactly from
  the sigmas, :func:`motion_from_commands`), change it, and publish every robot its new
  command with a larger ``seq``: the operator's own clock in milliseconds.
- ``status`` prints the command in force.

:class:`CommandKeeper` and :class:`OperatorLink` hold the logic and take their transport and
clock as arguments; the typer functions are thin shells.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Callable, Optional

import numpy as np
import typer

from phalanx.core.motion import scale_ramp
from phalanx.errors import InputError
from phalanx.operator.commands import OperatorModel, ScriptPlayer, ShapeMotion
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.wire import keys
from phalanx.wire.messages import OperatorCommand, unpack_f32

log = logging.getLogger("phalanx.operator")

Publish = Callable[[str, bytes], None]


def clock_ms() -> int:
    """The operator's own clock [ms]: sequence numbers of new commands."""
    return time.time_ns() // 1_000_000


def motion_from_commands(scenario, commands: dict[int, OperatorCommand]) -> ShapeMotion | None:
    """The shape motion that produced ``commands`` (robot id -> command), or None if empty."""
    return OperatorModel(scenario).motion(commands) if commands else None


@dataclass
class _Held:
    cmd: OperatorCommand
    since: float  # [s; keeper's clock] when this seq was first heard


class CommandKeeper:
    """Holds the newest command of every robot and republishes it.

    ``receive(key, payload)`` may be called from any thread; ``republish(now)`` publishes the
    commands in force, each with its scale evaluated ``now`` [s; keeper's monotonic clock].
    """

    def __init__(self, fleet: str, robots: list[int], decoder, encode, publish: Publish):
        self.fleet = fleet
        self.robots = list(robots)
        self.decoder = decoder
        self.encode = encode
        self.publish = publish
        self._held: dict[int, _Held] = {}
        self._lock = threading.Lock()
        self._now = time.monotonic
        self.dropped = 0
        self.republished = 0

    def receive(self, key: str, payload: bytes, now: float | None = None) -> None:
        try:
            msg = self.decoder.decode(key, payload)
        except Exception:
            msg = None
        if not isinstance(msg, OperatorCommand) or msg.robot not in self.robots:
            self.dropped += 1
            return
        t = self._now() if now is None else now
        with self._lock:
            held = self._held.get(msg.robot)
            if held is None or msg.seq > held.cmd.seq:
                self._held[msg.robot] = _Held(msg, t)

    def in_force(self) -> dict[int, OperatorCommand]:
        with self._lock:
            return {r: h.cmd for r, h in self._held.items()}

    def republish(self, now: float) -> int:
        with self._lock:
            held = list(self._held.values())
        for h in held:
            cmd = h.cmd
            if cmd.scale_rate != 0.0:
                scale, _ = scale_ramp(cmd.scale, cmd.scale_target, cmd.scale_rate, now - h.since)
                cmd = replace_cmd(cmd, scale=scale)
            self.publish(keys.op(self.fleet, cmd.robot), self.encode(cmd))
        self.republished += len(held)
        return len(held)


def replace_cmd(cmd: OperatorCommand, **fields) -> OperatorCommand:
    import msgspec

    return msgspec.structs.replace(cmd, **fields)


class OperatorLink:
    """The operator's side of the wire: learn the command in force, publish new ones.

    ``keeper`` collects what is heard on ``op/*``; ``publish(key, payload)`` sends.
    """

    def __init__(self, scenario, keeper: CommandKeeper, publish: Publish, encode):
        self.scenario = scenario
        self.model = OperatorModel(scenario)
        self.keeper = keeper
        self.publish = publish
        self.encode = encode
        self.last_seq = 0

    def wait_for_state(self, timeout_s: float, sleep=time.sleep) -> ShapeMotion | None:
        """Listen up to ``timeout_s`` [s] until every robot's command in force has been heard."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if len(self.keeper.in_force()) == len(self.model.robot_ids):
                break
            sleep(0.05)
        return self.current()

    def current(self) -> ShapeMotion | None:
        return motion_from_commands(self.scenario, self.keeper.in_force())

    def send(self, motion: ShapeMotion) -> int:
        """Publish ``motion`` to every robot with a fresh sequence number; returns it."""
        heard = max((c.seq for c in self.keeper.in_force().values()), default=0)
        seq = max(clock_ms(), heard + 1, self.last_seq + 1)
        self.last_seq = seq
        for cmd in self.model.commands(motion, seq):
            payload = self.encode(cmd)
            self.publish(keys.op(self.scenario.fleet, cmd.robot), payload)
            self.keeper.receive(keys.op(self.scenario.fleet, cmd.robot), payload)
        log.info("operator sent %s seq=%d robots=%d", motion.label, seq, len(self.model.robot_ids))
        return seq


def describe(motion: ShapeMotion | None) -> str:
    if motion is None:
        return "no command in force (is `phalanx operator serve` running?)"
    return (f"vx={motion.vx:g} m/s vy={motion.vy:g} m/s omega={math.degrees(motion.omega):g} deg/s "
            f"scale={motion.scale:g} target={motion.scale_target:g} rate={motion.scale_rate:g} 1/s "
            f"label={motion.label!r}")


# ---------------------------------------------------------------- session plumbing


class _Wire:
    """One operator session: ``op/*`` subscription into a keeper, publishers for ``op/K``."""

    def __init__(self, session, scenario):
        import zenoh

        from phalanx.wire.codec import decoder_for_kind, encode

        self.encode = encode
        self._session = session
        self._pubs = {}
        self._zenoh = zenoh
        robots = [r.id for r in scenario.robots]
        self.keeper = CommandKeeper(scenario.fleet, robots, decoder_for_kind("op", scenario.fleet), encode, self.publish)
        self._sub = session.declare_subscriber(
            keys.op(scenario.fleet, "*"), lambda s: self.keeper.receive(str(s.key_expr), s.payload.to_bytes()))

    def publish(self, key: str, payload: bytes) -> None:
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._session.declare_publisher(key, congestion_control=self._zenoh.CongestionControl.BLOCK)
            self._pubs[key] = pub
        pub.put(payload)

    def close(self) -> None:
        self._sub.undeclare()
        for p in self._pubs.values():
            p.undeclare()


@dataclass
class _Ctx:
    scenario_path: Optional[Path]
    overrides: list[str]
    credentials: Optional[Path]
    endpoint: Optional[str]
    listen_s: float

    def scenario(self):
        from phalanx.scenario import default_scenario_path, load_scenario

        return load_scenario(self.scenario_path or default_scenario_path(), self.overrides)


app = typer.Typer(help="Operator: command the formation's motion (per-robot sigmas and scale on op/K).",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)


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


def _with_wire(ctx: typer.Context, body: Callable[[object, _Wire], None]) -> None:
    import zenoh

    from phalanx.wire.session import open_client

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)
    c: _Ctx = ctx.obj
    if c.credentials is None:
        fail("--credentials (or PHALANX_CREDENTIALS) is required: the operator's file in the run directory")
    try:
        scn = c.scenario()
        with open_client(c.credentials, c.endpoint, connect_timeout_ms=5000) as session:
            wire = _Wire(session, scn)
            try:
                body(scn, wire)
            finally:
                time.sleep(0.1)  # let the last puts leave before the session closes
                wire.close()
    except InputError as exc:
        fail(str(exc))
    except zenoh.ZError as exc:
        fail(f"cannot open the operator's session ({exc}); is the router running?", 1)


def fail(message: str, code: int = 2) -> None:
    """Print an error and exit with ``code`` (2: bad input), no traceback."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


def _change(ctx: typer.Context, change: Callable[[ShapeMotion], ShapeMotion]) -> None:
    def body(scn, wire: _Wire) -> None:
        link = OperatorLink(scn, wire.keeper, wire.publish, wire.encode)
        current = link.wait_for_state(ctx.obj.listen_s)
        if current is None:
            log.info("operator heard no command in force; starting from stop at scale 1")
            current = ShapeMotion()
        new = change(current)
        seq = link.send(new)
        typer.echo(f"sent seq={seq}: {describe(new)}")

    _with_wire(ctx, body)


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
    def change(m: ShapeMotion) -> ShapeMotion:
        return m.scaling(m.scale, factor, over)

    _change(ctx, change)


@app.command()
def stop(ctx: typer.Context) -> None:
    """Stop translating and rotating (the scale stays)."""
    _change(ctx, lambda m: m.stopped())


@app.command()
def status(ctx: typer.Context) -> None:
    """Print the command in force, as the keeper republishes it."""
    def body(scn, wire: _Wire) -> None:
        link = OperatorLink(scn, wire.keeper, wire.publish, wire.encode)
        motion = link.wait_for_state(max(ctx.obj.listen_s, 1.2))
        held = wire.keeper.in_force()
        for robot in sorted(held):
            cmd = held[robot]
            typer.echo(f"robot {robot}: seq={cmd.seq} label={cmd.label!r} scale={cmd.scale:g}")
        typer.echo(f"in force: {describe(motion)}")

    _with_wire(ctx, body)


def load_script(path: Path):
    """Script steps from a TOML file with ``[[script]]`` entries (a scenario file works too)."""
    from phalanx.scenario import parse_scenario_file

    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise InputError(f"cannot read script {path}: {exc.strerror}; check the path") from None
    steps = parse_scenario_file(text, str(path)).script
    if not steps:
        raise InputError(f"{path} has no [[script]] steps; add e.g. [[script]] action = \"translate\" at_s = 0 "
                         "vx_m_s = 0.1 vy_m_s = 0")
    return steps


def play_script(link: OperatorLink, steps, stop_event: threading.Event, start: ShapeMotion | None = None,
                clock=time.monotonic) -> int:
    """Publish each change of a timed script at its time [s since start]; returns changes sent."""
    player = ScriptPlayer(steps, initial=start or ShapeMotion())
    t0 = clock()
    sent = 0
    for t in player.change_times():
        if t == 0.0 and not any(s.at_s == 0.0 for s in steps):
            continue
        while not stop_event.is_set() and clock() - t0 < t:
            stop_event.wait(min(0.1, t - (clock() - t0)))
        if stop_event.is_set():
            break
        link.send(player.motion_at(t))
        sent += 1
    return sent


@app.command()
def play(
    ctx: typer.Context,
    script: Annotated[Path, typer.Argument(help="TOML file with [[script]] steps (at_s in seconds from now).")],
) -> None:
    """Play a timed sequence of commands, starting from the command in force."""
    steps = load_script(script)
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator play")

    def body(scn, wire: _Wire) -> None:
        link = OperatorLink(scn, wire.keeper, wire.publish, wire.encode)
        current = link.wait_for_state(ctx.obj.listen_s)
        n = play_script(link, steps, stop_event, current)
        typer.echo(f"played {n} changes from {script}")

    _with_wire(ctx, body)


@app.command()
def serve(
    ctx: typer.Context,
    period: Annotated[float, typer.Option(help="Republish the command in force every this many seconds.")] = 0.5,
    play_scenario: Annotated[bool, typer.Option("--play-scenario/--no-play-scenario", help="Also play the scenario's [[script]] from start.")] = False,
    duration: Annotated[Optional[float], typer.Option(help="Stop after this many seconds (default: until SIGINT/SIGTERM).")] = None,
) -> None:
    """Keep the command in force and republish it to every robot (late joiners get it within a second)."""
    if period <= 0 or period > 1.0:
        raise typer.BadParameter(f"{period!r} s; pick a period in (0, 1] s so late joiners get the command within a second")
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator")
    if duration is not None:
        t = threading.Timer(duration, stop_event.set)
        t.daemon = True
        t.start()

    def body(scn, wire: _Wire) -> None:
        link = OperatorLink(scn, wire.keeper, wire.publish, wire.encode)
        current = link.wait_for_state(ctx.obj.listen_s)
        if current is None:
            link.send(ShapeMotion())
        log.info("operator keeper started fleet=%s robots=%d period_s=%g", scn.fleet, len(link.model.robot_ids), period)
        player = None
        if play_scenario and scn.script:
            player = threading.Thread(target=play_script, args=(link, scn.script, stop_event, link.current()),
                                      name="script", daemon=True)
            player.start()
        while not stop_event.wait(period):
            wire.keeper.republish(time.monotonic())
        log.info("operator keeper stopped republished=%d dropped=%d", wire.keeper.republished, wire.keeper.dropped)

    _with_wire(ctx, body)


@app.command()
def drive(ctx: typer.Context) -> None:
    """Keyboard teleop: arrows/wasd translate, q/e rotate, +/- scale, space stop, x quit."""
    from phalanx.operator.teleop import Teleop, run_terminal

    def body(scn, wire: _Wire) -> None:
        link = OperatorLink(scn, wire.keeper, wire.publish, wire.encode)
        current = link.wait_for_state(ctx.obj.listen_s) or ShapeMotion()
        run_terminal(Teleop(current), link.send)

    _with_wire(ctx, body)
