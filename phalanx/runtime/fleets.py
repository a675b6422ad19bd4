"""The fleets running on this host, for ``phalanx ps`` and ``phalanx logs``.

Each ``phalanx up`` registers itself in a per-user directory (:func:`registry`) as
``<pid>.json`` (fleet, run directory, router port, start time) and rewrites
``<run dir>/up.state.json`` about once a second with every process's pid, state and restarts;
it removes its entry when it ends. An entry whose ``up`` is gone (killed without cleaning up) is
left out and removed by the next :func:`running`. Logs are the run directory's
``logs/<role>.log``, which the launcher writes (:func:`follow` reads one as it grows).
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from phalanx.errors import InputError

STATE_FILE = "up.state.json"


def registry() -> Path:
    """Where running fleets register: ``$PHALANX_FLEETS``, else ``phalanx-<uid>/fleets`` under
    ``$XDG_RUNTIME_DIR`` or the temporary directory."""
    if os.environ.get("PHALANX_FLEETS"):
        return Path(os.environ["PHALANX_FLEETS"])
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return Path(base) / f"phalanx-{os.getuid()}" / "fleets"


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _write(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


@dataclass
class RunningFleet:
    """One registered ``phalanx up``: who, where, and its processes as it last wrote them."""

    pid: int
    fleet: str
    run_dir: Path
    port: int
    started: float
    processes: dict[str, dict[str, Any]] = field(default_factory=dict)
    t_s: float | None = None
    duration_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "pid": self.pid,
            "fleet": self.fleet,
            "run_dir": str(self.run_dir),
            "port": self.port,
            "started": self.started,
            "t_s": self.t_s,
            "duration_s": self.duration_s,
            "processes": self.processes,
        }

    def lines(self) -> list[str]:
        up = f"{self.t_s:.0f}/{self.duration_s:g} s" if self.t_s is not None and self.duration_s else "starting"
        out = [f"fleet {self.fleet}  up pid {self.pid}  router tcp/127.0.0.1:{self.port}  {up}  run dir {self.run_dir}"]
        for name, p in sorted(self.processes.items()):
            state = "running" if p.get("alive") else "dead"
            out.append(f"  {name:<12} pid {p.get('pid') or '-':>7}  {state:<8} restarts {p.get('restarts', 0)}")
        return out


class Registration:
    """What ``phalanx up`` keeps while it runs: its entry in the registry and its state file."""

    def __init__(self, fleet: str, run_dir: Path, port: int, pid: int | None = None, directory: Path | None = None):
        self.pid = os.getpid() if pid is None else pid
        self.run_dir = Path(run_dir)
        self.directory = registry() if directory is None else Path(directory)
        self.entry = self.directory / f"{self.pid}.json"
        self.directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        _write(
            self.entry,
            {"pid": self.pid, "fleet": fleet, "run_dir": str(self.run_dir), "port": port, "started": time.time()},
        )

    def update(self, processes: dict[str, dict[str, Any]], t_s: float, duration_s: float) -> None:
        """Rewrite the state file: every process's ``pid``, ``alive``, ``restarts``; the run's time."""
        _write(self.run_dir / STATE_FILE, {"processes": processes, "t_s": t_s, "duration_s": duration_s})

    def close(self) -> None:
        self.entry.unlink(missing_ok=True)


def running(directory: Path | None = None) -> list[RunningFleet]:
    """The fleets whose ``up`` is alive, oldest first; entries of dead ones are removed."""
    where = registry() if directory is None else Path(directory)
    found = []
    for entry in sorted(where.glob("*.json")) if where.is_dir() else []:
        try:
            data = json.loads(entry.read_text())
            fleet = RunningFleet(
                int(data["pid"]), str(data["fleet"]), Path(data["run_dir"]), int(data["port"]), float(data["started"])
            )
        except (OSError, ValueError, KeyError, TypeError):
            continue  # half-written, or not ours
        if not alive(fleet.pid):
            entry.unlink(missing_ok=True)
            continue
        try:
            state = json.loads((fleet.run_dir / STATE_FILE).read_text())
            fleet.processes = dict(state.get("processes", {}))
            fleet.t_s, fleet.duration_s = state.get("t_s"), state.get("duration_s")
        except (OSError, ValueError):
            pass  # not written yet
        found.append(fleet)
    return sorted(found, key=lambda f: f.started)


def log_file(role: str, run_dir: Path | None = None, fleets: list[RunningFleet] | None = None) -> Path:
    """``<run dir>/logs/<role>.log`` of ``run_dir``, or of the one fleet running here."""
    if run_dir is None:
        fleets = running() if fleets is None else fleets
        if not fleets:
            raise InputError("no fleet is running here (phalanx ps lists none); give --run-dir DIR of a run")
        if len(fleets) > 1:
            dirs = ", ".join(str(f.run_dir) for f in fleets)
            raise InputError(f"{len(fleets)} fleets are running ({dirs}); pick one with --run-dir DIR")
        run_dir = fleets[0].run_dir
    logs = Path(run_dir) / "logs"
    path = logs / f"{role}.log"
    if not path.is_file():
        roles = sorted(p.stem for p in logs.glob("*.log")) if logs.is_dir() else []
        raise InputError(
            f"{role!r} has no log in {logs}; give one of: {', '.join(roles) or '(none: is it a run directory?)'}"
        )
    return path


def follow(
    path: Path,
    echo: Callable[[str], None],
    *,
    keep_going: Callable[[], bool],
    poll_s: float = 0.2,
    sleep: Callable[[float], None] = time.sleep,
) -> None:
    """Echo ``path``'s lines, then the lines added to it, while ``keep_going()``; the lines written
    by the time it turns false are echoed too. A log that is replaced (restart) is reopened."""
    f = open(path, encoding="utf-8", errors="replace")
    try:
        partial = ""
        while True:
            going = keep_going()
            chunk = f.read()
            if chunk:
                text = partial + chunk
                *done, partial = text.split("\n")
                for line in done:
                    echo(line)
            if not going:
                if partial:
                    echo(partial)
                return
            if not chunk:
                if path.exists() and path.stat().st_ino != os.fstat(f.fileno()).st_ino:
                    f.close()
                    f = open(path, encoding="utf-8", errors="replace")
                sleep(poll_s)
    finally:
        f.close()
