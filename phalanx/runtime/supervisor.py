"""Supervision of a run's processes: restart the dead with backoff, and die with the launcher.

:class:`Supervisor` watches the children of a :class:`phalanx.runtime.launcher.Fleet`. A child
that exits on its own is restarted after a backoff that grows with every quick death of the
same child (:class:`~phalanx.roles.RestartPolicy`, declared per role in :mod:`phalanx.roles`), up
to a budget of restarts in a sliding window; past it the supervisor gives up on that child
and the run ends unhealthy. Every restart is logged and counted::

    up restarted name=world pid=12345 restarts=1 backoff_s=0.5 resume=<run dir>/world.snapshot.json

How a restarted child resumes (the fleet's state lives on the wire, in the run directory and
in the agents):

- an agent starts from its configuration and re-converges from the scans it gets;
- the world resumes from its last snapshot (``phalanx world --snapshot FILE`` writes one
  every second; the restart adds ``--resume FILE``): positions and world time, not the
  scenario's start;
- the operator's keeper restores the commands in force from its state file (``phalanx
  operator serve --state FILE``) and resumes the scenario's script where it was, not from
  its start;
- the router comes back on the same port; every client reconnects by itself;
- the recorder appends nothing to a crashed file: it writes the next segment
  (``<stem>.001.mcap``, ...) so the first one stays as the crash left it.

**Parent death.** A child must not outlive the launcher, even when the launcher is killed
with SIGKILL. The launcher puts its pid in the child's environment (:data:`PARENT_ENV`); the
child, first thing in ``python -m phalanx`` (:func:`adopt_parent_death`), asks the kernel with
``prctl(PR_SET_PDEATHSIG, SIGTERM)`` to send it SIGTERM when its parent dies, then checks that
its parent is still the launcher (if the launcher died before the call, it stops at once).
SIGTERM is the ordinary stop of every Phalanx process (the recorder finishes its file). The
call is made in the child rather than in a ``preexec_fn``: the launcher has a Zenoh session
(threads) open when it restarts a child, and Python code between fork and exec in a threaded
process may deadlock; ``subprocess`` without ``preexec_fn`` forks and execs at once. The
kernel sends the signal when the *thread* that forked the child exits, so the launcher spawns
every child from its main thread.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phalanx.roles import NO_RESTART, ROLES, RestartPolicy, process_policy

log = logging.getLogger("phalanx.up")

PARENT_ENV = "PHALANX_PARENT_PID"
"""Environment variable with the launcher's pid: the child dies when that process does."""

PR_SET_PDEATHSIG = 1


def adopt_parent_death(environ: dict | None = None) -> bool:
    """In a child of ``phalanx up``: get SIGTERM when the launcher dies (Linux); returns whether set.

    Does nothing without :data:`PARENT_ENV` (a process started by hand) or off Linux. The
    variable is removed from the environment so that this process's own children do not
    mistake it for theirs.
    """
    env = os.environ if environ is None else environ
    raw = env.pop(PARENT_ENV, None)
    if not raw or not sys.platform.startswith("linux"):
        return False
    try:
        parent = int(raw)
    except ValueError:
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent:  # the launcher died before the call: stop now
        os.kill(os.getpid(), signal.SIGTERM)
    return True


DEFAULT_POLICIES: dict[str, RestartPolicy] = {
    p: process_policy(p)
    for p in dict.fromkeys(r.process for r in ROLES.values() if r.process)
    if process_policy(p).restart
}
"""Process role -> its restart policy, from the role table (:data:`phalanx.roles.ROLES`)."""


def role_of(name: str) -> str:
    """``agent-3`` -> ``agent``; other child names are their roles."""
    return "agent" if name.startswith("agent-") else name


@dataclass
class ChildRecord:
    """What the supervisor knows of one child name across its restarts."""

    restarts: int = 0
    quick_deaths: int = 0
    deaths: list[float] = field(default_factory=list)  # [s; monotonic]
    due: float | None = None  # a restart is scheduled at this time [s; monotonic]
    gave_up: bool = False
    last_rc: int | None = None


class Supervisor:
    """Restart ``fleet``'s children that die, per ``policies`` (role -> :class:`RestartPolicy`).

    ``poll()`` is called from the launcher's main thread (see the module doc on parent death);
    it never blocks. ``argv_for(name)`` gives the command line of a restart (the fleet's own
    resume-aware one by default).
    """

    def __init__(
        self,
        fleet,
        policies: dict[str, RestartPolicy] | None = None,
        *,
        enabled: bool = True,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.fleet = fleet
        self.policies = dict(DEFAULT_POLICIES if policies is None else policies)
        self.enabled = enabled
        self.clock = clock
        self.records: dict[str, ChildRecord] = {}

    def policy(self, name: str) -> RestartPolicy:
        if not self.enabled:
            return NO_RESTART
        return self.policies.get(role_of(name), NO_RESTART)

    def record(self, name: str) -> ChildRecord:
        return self.records.setdefault(name, ChildRecord())

    @property
    def restarts(self) -> int:
        """Restarts made so far, all children."""
        return sum(r.restarts for r in self.records.values())

    def restarts_by_name(self) -> dict[str, int]:
        return {n: r.restarts for n, r in self.records.items() if r.restarts}

    def gave_up(self) -> list[str]:
        return [n for n, r in self.records.items() if r.gave_up]

    def pending(self) -> list[str]:
        return [n for n, r in self.records.items() if r.due is not None]

    def poll(self, start: bool = True) -> list[str]:
        """Look for deaths, schedule their restarts, start those that are due (unless ``start``
        is false: the run is ending); returns the names started."""
        now = self.clock()
        for child in self.fleet.check():
            self._died(child, now)
        started: list[str] = []
        if not start:
            return started
        for name, rec in self.records.items():
            if rec.due is not None and now >= rec.due and not self.fleet.stopping:
                rec.due = None
                self._restart(name, rec, now)
                started.append(name)
        return started

    def _died(self, child, now: float) -> None:
        rec = self.record(child.name)
        rec.last_rc = child.returncode
        pol = self.policy(child.name)
        if not pol.restart:
            rec.gave_up = True
            return
        quick = now - child.started_at < pol.healthy_after_s
        k = rec.quick_deaths if quick else 0  # quick deaths in a row before this one
        rec.quick_deaths = k + 1 if quick else 0
        rec.deaths = [t for t in rec.deaths if now - t < pol.window_s] + [now]
        if len(rec.deaths) > pol.max_restarts:
            rec.gave_up = True
            log.error(
                "up gave up name=%s restarts=%d deaths_in_window=%d window_s=%g",
                child.name,
                rec.restarts,
                len(rec.deaths),
                pol.window_s,
            )
            return
        backoff = pol.backoff(k)
        rec.due = now + backoff
        log.info("up restart scheduled name=%s in_s=%.1f", child.name, backoff)

    def _restart(self, name: str, rec: ChildRecord, now: float) -> None:
        argv = restart_argv(self.fleet, name)
        child = self.fleet.spawn(name, argv)
        rec.restarts += 1
        resume = ""
        if "--resume" in argv:
            resume = f" resume={argv[argv.index('--resume') + 1]}"
        log.info("up restarted name=%s pid=%d restarts=%d%s", name, child.pid, rec.restarts, resume)

    def summary(self) -> str:
        """``restarts=3 (agent-2:1 world:2)``, or ``restarts=0``."""
        by = self.restarts_by_name()
        if not by:
            return "restarts=0"
        return f"restarts={self.restarts} (" + " ".join(f"{n}:{k}" for n, k in sorted(by.items())) + ")"


def restart_argv(fleet, name: str) -> list[str]:
    """The command line that restarts child ``name`` of ``fleet`` so that it resumes (module doc)."""
    old = fleet.children[name].argv
    argv = list(old)
    if name == "world":
        snap = getattr(fleet, "snapshot_path", None)
        if snap is not None and Path(snap).exists() and "--resume" not in argv:
            argv += ["--resume", str(snap)]
    # the recorder needs nothing more: it writes the next free segment of --out by itself
    # (phalanx.recording.segments)
    return argv


def prepare_run_dir(path: Path | None, force: bool) -> Path | None:
    """The run directory to create: ``path`` as it is if new or empty; with ``force``, an old
    run directory (one with ``run.json``) emptied first. Anything else is a clear error."""
    import shutil  # start-up: this module loads first in every process, before parent death is adopted

    from phalanx.errors import (
        InputError,  # start-up: this module loads first in every process, before parent death is adopted
    )
    from phalanx.runtime.session import (
        RUN_FILE,  # start-up: this module loads first in every process, before parent death is adopted
    )

    if path is None:
        return None
    root = Path(path)
    if not root.exists() or not any(root.iterdir()):
        return root
    if not force:
        raise InputError(
            f"--run-dir {root} exists and is not empty; pass --force to reuse it (its old run "
            "is deleted), or pick a new path"
        )
    if not (root / RUN_FILE).exists():
        raise InputError(
            f"--run-dir {root} is not a Phalanx run directory (no {RUN_FILE}); --force only "
            "reuses run directories, pick a new path"
        )
    for child in root.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child)
        else:
            child.unlink()
    return root


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def fleet_size_overrides(scenario_path: Path, overrides: list[str], agents: int) -> tuple[list[str], Any]:
    """Overrides that make ``scenario_path`` a fleet of ``agents`` robots (its own shape when it
    has that many): the triangle for 3, else the triangular lattice if it is rigid, else the
    triangulated polygon (rigid for every n). Per-robot entries of robots beyond ``agents`` are
    dropped (the paper's square sets a bias for robot 4). Returns them with the scenario they
    resolve to (resolved once, here)."""
    import tomllib  # start-up: this module loads first in every process, before parent death is adopted

    from phalanx.errors import (
        InputError,  # start-up: this module loads first in every process, before parent death is adopted
    )
    from phalanx.scenario.examples import (
        find_scenario,  # start-up: this module loads first in every process, before parent death is adopted
    )
    from phalanx.scenario.load import (
        load_scenario,  # start-up: this module loads first in every process, before parent death is adopted
    )

    path = find_scenario(scenario_path)
    try:
        raw = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError):
        raw = {}
    entries = [r for r in raw.get("robots", []) if isinstance(r, dict)]
    keep = [r for r in entries if isinstance(r.get("id"), int) and r["id"] <= agents]
    trim = [f"robots={_toml_value(keep)}"] if len(keep) != len(entries) else []
    shapes = [['formation.shape="triangle"', "formation.robots=3"]] if agents == 3 else []
    shapes += [
        ['formation.shape="lattice"', f"formation.robots={agents}"],
        ['formation.shape="polygon"', f"formation.robots={agents}"],
    ]
    last: Exception | None = None
    for shape in shapes:
        candidate = list(overrides) + trim + shape
        try:
            scenario = load_scenario(path, candidate)
            if scenario.n == agents:
                return candidate, scenario
        except (InputError, ValueError) as exc:
            last = exc
    raise InputError(
        f"--agents {agents}: no rigid formation of {agents} robots from this scenario ({last}); "
        "give a scenario with that many robots"
    )


class ReconnectWatch:
    """After a router restart: how long until every client is heard again.

    ``started()`` when the new router is spawned; ``poll(status)`` (a
    :class:`phalanx.runtime.status.FleetStatus`) from the launcher's loop notes when the port
    accepts again, then when every robot's telemetry and the world's truth have been heard since
    (the world, the agents and the launcher's own session all reconnected by themselves), and logs::

        up reconnected after router restart clients=5 in_s=0.84 since_restart_s=1.90
    """

    def __init__(self, host: str, port: int, clock: Callable[[], float] = time.monotonic):
        self.host, self.port, self.clock = host, port, clock
        self.spawned: float | None = None
        self.listening: float | None = None
        self.results: list[tuple[float, float]] = []  # (since listening, since spawn) [s]

    def started(self) -> None:
        self.spawned, self.listening = self.clock(), None

    def poll(self, status) -> float | None:
        """Returns the reconnection time [s since the port accepts] once, when every client is back."""
        if self.spawned is None:
            return None
        now = self.clock()
        if self.listening is None:
            try:
                with socket.create_connection((self.host, self.port), timeout=0.05):
                    self.listening = now
            except OSError:
                return None
        heard = [r.last_heard for r in status.robots.values()] + [status.truth_heard]
        if all(h is not None and h > self.listening for h in heard):
            back = max(heard)
            result = (back - self.listening, back - self.spawned)
            self.results.append(result)
            log.info(
                "up reconnected after router restart clients=%d in_s=%.2f since_restart_s=%.2f",
                len(heard),
                result[0],
                result[1],
            )
            self.spawned = None
            return result[0]
        return None
