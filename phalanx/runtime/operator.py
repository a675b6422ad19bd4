"""The operator's verbs over Zenoh, and the keeper process (the command line of
``phalanx operator`` is :mod:`phalanx.cli.operator`).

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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from phalanx.build import build_file_player, build_keeper, build_player
from phalanx.clock import WallClock
from phalanx.errors import InputError, RunError
from phalanx.loop import Loop, run_loops
from phalanx.network.model import with_network
from phalanx.operator.commands import OperatorModel, ScriptTimeline, ShapeMotion, within_limits
from phalanx.operator.confirm import FleetWatch
from phalanx.operator.keeper import RESTART_HOLD, CommandKeeper, OperatorLink, describe
from phalanx.operator.teleop import Teleop, run_terminal
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.runtime.logins import SessionCensus
from phalanx.runtime.session import KEEPER, OPERATOR, load_credentials, open_client
from phalanx.runtime.transport import ZenohTransport
from phalanx.scenario.load import load_scenario
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.schema import Scenario, ScriptStep
from phalanx.wire import keys as wire_keys
from phalanx.wire.codec import encode
from phalanx.wire.messages import OperatorCommand
from phalanx.wire.transport import Transport

SHAPE_WAIT_S = 2.5
"""How long a verb listens for the fleet's shape (the world publishes it every second) [s]."""

log = logging.getLogger("phalanx.operator")


@dataclass
class OperatorTarget:
    """The fleet a verb commands: the options every operator verb shares."""

    scenario_path: Path | None
    overrides: list[str]
    credentials: Path | None
    endpoint: str | None
    listen_s: float
    _scenario: Scenario | None = None

    @property
    def explicit(self) -> bool:
        """Whether the user named a scenario (or overrides) rather than asking the fleet."""
        return self.scenario_path is not None or bool(self.overrides)

    def scenario(self) -> Scenario:
        """The scenario named (or the default one), loaded and resolved once per process."""
        if self._scenario is None:
            self._scenario = load_scenario(self.scenario_path, self.overrides)
        return self._scenario

    def model(self) -> OperatorModel:
        """The operator's model of the scenario named (only its shape, graph and limits)."""
        return OperatorModel(self.scenario())


@dataclass
class Session:
    """What a verb body works with: the fleet's model, the keeper, the fleet watch, the clock."""

    model: OperatorModel
    keeper: CommandKeeper
    watch: FleetWatch
    clock: WallClock
    transport: ZenohTransport
    network: list[Loop] = field(default_factory=list)


def with_fleet(
    target: OperatorTarget,
    body: Callable[[Session], None],
    *,
    period_s: float | None = None,
    from_fleet: bool = True,
) -> None:
    """Open the operator's session, learn the fleet, and run ``body`` with a keeper that hears
    ``op/*`` (and republishes every ``period_s`` when hosted as a loop).

    ``from_fleet``: learn robots, shape and limits from ``world/shape`` (a scenario given must
    match them); else (the keeper ``serve``) use the scenario given or the default one. Raises
    ``InputError`` for a bad option, ``RunError`` when there is no router or no fleet to command.
    """
    c = target
    user = OPERATOR if from_fleet else KEEPER  # the keeper has an identity of its own, bound to one session
    if c.credentials is None:
        raise InputError(
            "--credentials FILE is required (after the verb, before it, or as PHALANX_CREDENTIALS): "
            f"the {user}'s file in the run directory, <run dir>/credentials/{user}.json"
        )
    creds = load_credentials(c.credentials)
    if creds.user != user:
        raise InputError(
            f"{c.credentials} holds the credentials of {creds.user!r}, which may not "
            f"{'command the fleet' if from_fleet else 'keep its commands'}; use <run dir>/credentials/{user}.json"
        )
    named = c.model() if (c.explicit or not from_fleet) else None
    try:
        with open_client(c.credentials, c.endpoint, connect_timeout_ms=5000) as session:
            with ZenohTransport(session) as zenoh_t:
                clock = WallClock()
                watch = FleetWatch(zenoh_t, creds.fleet)
                transport: Transport = zenoh_t
                network: list[Loop] = []
                if not from_fleet:  # the keeper's op/K go through the scenario's network model
                    scn = c.scenario()
                    transport, network = with_network(zenoh_t, scn.network, clock.timebase, scn.seed)
                model = named
                if from_fleet:
                    shape = watch.wait_for_shape(max(c.listen_s, SHAPE_WAIT_S))
                    if shape is None and named is None:
                        raise RunError(
                            f"heard no fleet shape on world/shape within {max(c.listen_s, SHAPE_WAIT_S):g} s: is the "
                            f"fleet {creds.fleet!r} running (phalanx up)? Or name it with --scenario"
                        )
                    if shape is not None:
                        running = OperatorModel.from_fleet_shape(shape)
                        if named is not None and (why := named.mismatch(running)) is not None:
                            raise InputError(
                                f"--scenario {c.scenario_path or '(default)'} does not match the running fleet: it has "
                                f"{why}; drop --scenario to use the running fleet's own"
                            )
                        model = running
                if model is None:
                    raise RunError("no fleet to command: name it with --scenario, or start it (phalanx up)")
                keeper = build_keeper(model, transport, clock, period_s=period_s, listen_s=c.listen_s)
                try:
                    body(Session(model, keeper, watch, clock, zenoh_t, network))
                finally:
                    time.sleep(0.1)  # let the last puts leave before the session closes
    except zenoh.ZError as exc:
        raise RunError(f"cannot open the operator's session ({exc}); is the router running?") from None


def send_confirmed(
    s: Session,
    motion: ShapeMotion,
    *,
    wait_s: float,
    no_wait: bool,
    clamp: bool,
    from_scale: float | None = None,
    echo: Callable[[str], None] = print,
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


def change(
    target: OperatorTarget,
    edit: Callable[[ShapeMotion], ShapeMotion],
    *,
    wait_s: float,
    no_wait: bool,
    clamp: bool,
    echo: Callable[[str], None] = print,
) -> bool:
    """Apply ``edit`` to the command in force (stop at scale 1 if none is heard), send it to
    every robot and wait for them; returns whether every robot confirmed."""
    ok = True

    def body(s: Session) -> None:
        nonlocal ok
        current = s.keeper.link.wait_for_state(target.listen_s)
        if current is None:
            log.info("operator heard no command in force; starting from stop at scale 1")
            current = ShapeMotion()
        ok = send_confirmed(
            s, edit(current), wait_s=wait_s, no_wait=no_wait, clamp=clamp, from_scale=current.scale, echo=echo
        )

    with_fleet(target, body)
    return ok


@dataclass(frozen=True)
class FleetStatus:
    """What ``operator status`` shows: per robot what was sent and what it reports, and the command in force."""

    robots: dict[int, dict[str, Any]]
    in_force: ShapeMotion | None
    duplicate_logins: dict[str, list[str]] = field(default_factory=dict)
    """user -> zids of its sessions, for single-session users logged in twice (the census)."""
    unidentified_sessions: list[str] = field(default_factory=list)
    """zids of sessions the router announces as named by no identity (runtime/logins.py)."""

    def to_json(self) -> dict[str, Any]:
        motion = self.in_force
        return {
            "robots": {str(r): row for r, row in self.robots.items()},
            "duplicate_logins": self.duplicate_logins,
            "unidentified_sessions": self.unidentified_sessions,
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
                "held_after_restart": motion.label.startswith(RESTART_HOLD),
            },
        }

    def lines(self) -> list[str]:
        out = []
        for r, row in self.robots.items():
            mark = "confirmed" if row["confirmed"] else "NOT confirmed"
            out.append(
                f"robot {r}: sent seq={row['sent_seq']} label={row['label']!r} robot seq={row['robot_seq']} "
                f"state={row['state']} {mark}"
            )
        out.append(f"in force: {describe(self.in_force)}")
        if self.in_force is not None and self.in_force.label.startswith(RESTART_HOLD):
            out.append(
                "the keeper restarted: the command in force before it died is held (stopped, scale kept), "
                "not moving; send a new command to move"
            )
        for user, zids in sorted(self.duplicate_logins.items()):
            out.append(f"DUPLICATE LOGIN {user}: {len(zids)} sessions ({', '.join(zids)})")
        if self.unidentified_sessions:
            out.append(
                f"UNIDENTIFIED SESSION {', '.join(self.unidentified_sessions)}: no identity names it "
                "(a password used without its session id, or a raw client); the router's log has its address"
            )
        return out


def fleet_status(target: OperatorTarget) -> FleetStatus:
    """The command in force, as the keeper republishes it, and what every robot reports."""
    result: list[FleetStatus] = []

    def body(s: Session) -> None:
        census = SessionCensus(s.transport.session, s.model.fleet)  # with history: who is in now
        motion = s.keeper.link.wait_for_state(max(target.listen_s, 1.2))
        held = s.keeper.in_force()
        heard = s.watch.heard()
        now = s.watch.now()

        def robot_row(r: int) -> dict[str, Any]:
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

        result.append(
            FleetStatus(
                {r: robot_row(r) for r in s.model.robot_ids},
                motion,
                duplicate_logins=census.duplicates(),
                unidentified_sessions=census.unidentified(),
            )
        )
        census.close()

    with_fleet(target, body)
    return result[0]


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
    player = build_file_player(link, steps, clock, start_after_s=start_after_s)
    run_loops([player], clock.timebase, stop=stop_event)
    return player.sent


def play(target: OperatorTarget, steps: list[ScriptStep]) -> int:
    """Play a timed sequence of commands, starting from the command in force, until its last
    change or SIGINT/SIGTERM; the whole script is refused before it starts if a change is beyond
    the limits. Returns the changes sent."""
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator play")
    sent = 0

    def body(s: Session) -> None:
        nonlocal sent
        s.keeper.link.wait_for_state(target.listen_s)
        timeline = ScriptTimeline(steps, initial=s.keeper.link.current() or ShapeMotion())
        for t in timeline.change_times():
            within_limits(timeline.motion_at(t), s.model.limits)  # refuse the whole script before it starts
        sent = play_script(s.keeper.link, steps, stop_event, s.clock)

    with_fleet(target, body)
    return sent


def serve_keeper(
    target: OperatorTarget,
    *,
    period_s: float,
    play_scenario: bool,
    duration_s: float | None,
    state: Path | None,
) -> None:
    """Keep the command in force and republish it to every robot until SIGINT/SIGTERM or
    ``duration_s`` (late joiners get it within a second; the republish renews every robot's
    lease on it); ``state``: the file a restarted keeper restores the commands in force from."""
    if period_s <= 0 or period_s > 1.0:
        raise InputError(
            f"--period {period_s!r} s; pick a period in (0, 1] s so late joiners get the command within a second"
        )
    stop_event = threading.Event()
    install_stop_signals(stop_event, "operator")

    def body(s: Session) -> None:
        keeper, clock = s.keeper, s.clock
        loops: list[Any] = [*s.network, keeper]
        scn = target.scenario()
        saved = KeeperState(state, keeper, clock) if state is not None else None
        restored = saved.restore() if saved is not None else None
        if play_scenario and scn.script:
            loops.append(build_player(scn, keeper, s.transport, clock, resume=restored is not None))
        if saved is not None:
            loops.append(saved)
        until = None if duration_s is None else clock.timebase.now() + duration_s
        run_loops(
            loops,
            clock.timebase,
            stop=stop_event,
            until=until,
            on_error=lambda loop, exc: log.error("operator %s failed: %s", type(loop).__name__, exc),
        )
        log.info("operator keeper stopped republished=%d dropped=%d", s.keeper.republished, s.keeper.dropped)

    with_fleet(target, body, period_s=period_s, from_fleet=False)


class KeeperState:
    """A loop that saves the keeper's commands in force to a file, atomically, every
    ``period_s`` [s]; :meth:`restore` loads them into a new keeper.

    After a keeper's crash nobody republishes ``op/*``: a new keeper that only listened would
    hear nothing and put a stop in force. With its state file it restores the commands in force
    instead, and puts them in force *held* (:meth:`CommandKeeper.hold_restored`: stopped, the scale
    where it was, a new ``seq``): nobody was at the controls while the keeper was down, so nothing
    moves again until an operator sends a new command. Its script player resumes at the world's
    time (the script runs on world time: :class:`ScriptPlayer`).
    """

    priority = 2
    reactive = False

    def __init__(self, path: Path, keeper: CommandKeeper, clock: WallClock, period_s: float = 0.5):
        self.path = Path(path)
        self.keeper = keeper
        self.clock = clock
        self.period_s = period_s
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
        seq = self.keeper.hold_restored()
        log.info("operator restored commands=%d from=%s held seq=%s", n, self.path, seq)
        return data

    def save(self) -> None:
        cmds = [msgspec.to_builtins(cmd) for cmd in self.keeper.in_force().values()]
        text = json.dumps({"commands": cmds}, default=str)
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


def drive(target: OperatorTarget, *, clamp: bool, echo: Callable[[str], None] = print) -> None:
    """Keyboard teleop on this terminal until x; then report which robots confirmed the last key."""

    def body(s: Session) -> None:
        current = s.keeper.link.wait_for_state(target.listen_s) or ShapeMotion()
        lim = s.model.limits
        teleop = Teleop(current, limits=lim)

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
                echo(line)

    with_fleet(target, body)
