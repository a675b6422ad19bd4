"""The agent template: one pre-imported process that forks every agent of ``phalanx up``.

Starting an agent as a fresh interpreter costs about 0.45 s of CPU in imports alone (numpy,
zenoh, msgspec, the scenario types, the agent's loop); 256 of them are two minutes of both
cores before the first tick. The template (``phalanx agent-template``, started by ``up`` with
:mod:`subprocess` like every other child) imports what an agent runs once, opens no Zenoh
session and starts no thread, and then forks one process per agent on request. Each agent is
still its own OS process: it reads its own configuration and credentials file *after* the fork
(the template never reads either), builds its own clock, opens its own Zenoh session and runs
its own loop. Zenoh's runtime starts with a process's first session, so nothing of it exists
in the template when it forks (docs/SCALING.md has the measurement; never fork after a session
is open).

So that ``up`` supervises a forked agent exactly as a spawned one (its exit status, its
restart, its signals), ``up`` makes itself a *child subreaper* (``prctl(PR_SET_CHILD_SUBREAPER)``)
and the template forks twice: the intermediate process exits at once, and the agent is
reparented to ``up``, which waits for it with :func:`os.waitpid` like any child of its own
(:class:`ForkedProcess`). The agent then asks for SIGTERM on ``up``'s death as every child does
(:func:`phalanx.runtime.supervisor.adopt_parent_death`).

Every agent stays in the template's session (the template is started in a session of its own,
away from the terminal's Ctrl-C), so all of a fleet's agents are *one* scheduling group where
the kernel groups by session (``sched_autogroup``, on by default on desktop and many server
kernels): on a machine short of cores the router and the world, each a group of its own, then
get as much CPU as all the agents together, not 1/256 of it each. Measured at 256 agents on a
2-core machine oversubscribed by other work, with one session per agent: the router got 5 % of
a core, logins timed out and were retried, 16 to 33 agents gave up.

The protocol on the template's stdin and stdout is one JSON object per line: a request
``{"argv": [...], "log": PATH}`` (the ``phalanx`` arguments of the agent and its log file), the
answer ``{"pid": PID}`` once the agent is ``up``'s child, or ``{"error": TEXT}``. The template
exits when its stdin closes.

Log lines (the template's own log)::

    agent-template ready pid=12345 imports_s=0.41
    agent-template forked pid=12399 argv=agent --config ...
    agent-template stopped forked=256
"""

from __future__ import annotations

import ctypes
import gc
import json
import logging
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

from phalanx.runtime.supervisor import PARENT_ENV, adopt_parent_death

log = logging.getLogger("phalanx.template")

PR_SET_CHILD_SUBREAPER = 36

TEMPLATE_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
"""The template's environment on top of ``up``'s: numpy's BLAS with one thread, so the template
has no thread when it forks (OpenBLAS starts one per core at import) and no agent carries idle
BLAS threads (an agent's matrices are a few by a few)."""

READY_TIMEOUT_S = 60.0
"""How long ``up`` waits for the template's imports [s] (0.5 s on an idle machine)."""

FORK_TIMEOUT_S = 30.0
"""How long ``up`` waits for one fork's answer [s] (a few ms)."""


class TemplateError(RuntimeError):
    """The template did not start or did not answer; ``up`` then spawns agents itself."""


def become_subreaper() -> bool:
    """Make this process the reaper of its orphaned descendants (Linux); returns whether set."""
    if not sys.platform.startswith("linux"):
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0


class ForkedProcess:
    """An agent forked by the template and reparented to this process: the part of
    :class:`subprocess.Popen` that ``up`` and its supervisor use (``pid``, ``returncode``,
    ``poll``, ``wait``, ``send_signal``)."""

    def __init__(self, pid: int):
        self.pid = pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # not reparented to us (no subreaper): it is gone or not ours
                self.returncode = -1 if not Path(f"/proc/{self.pid}").exists() else None
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.001
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout or 0.0)
            time.sleep(delay)  # polling an exit status: waitpid has no timeout
            delay = min(delay * 2, 0.05)
        return self.returncode  # type: ignore[return-value]  # poll() set it

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)


class AgentTemplate:
    """``up``'s handle on the template process: :meth:`fork` an agent, :meth:`close` it."""

    def __init__(self, command: list[str], log_path: Path, env: dict[str, str]):
        if not become_subreaper():
            raise TemplateError("this system cannot reparent forked agents (no PR_SET_CHILD_SUBREAPER)")
        with open(log_path, "ab") as fh:
            self.proc = subprocess.Popen(
                [*command, "agent-template"],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=fh,
                env={**env, **TEMPLATE_ENV},
                start_new_session=True,
            )
        self.forked = 0
        answer = self._answer(READY_TIMEOUT_S)
        if answer.get("ready") is not True:
            raise TemplateError(f"the agent template did not start: {answer}")

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def _answer(self, timeout_s: float) -> dict[str, Any]:
        out = self.proc.stdout
        assert out is not None  # noqa: S101 - opened with stdout=PIPE above
        ready, _, _ = select.select([out], [], [], timeout_s)
        if not ready:
            raise TemplateError(f"the agent template did not answer within {timeout_s:g} s")
        line = out.readline()
        if not line:
            raise TemplateError(f"the agent template exited (status {self.proc.wait()})")
        try:
            answer = json.loads(line)
        except ValueError:
            raise TemplateError(f"the agent template answered {line[:80]!r}") from None
        return answer if isinstance(answer, dict) else {"error": repr(answer)}

    def fork(self, argv: list[str], log_path: Path) -> ForkedProcess:
        """Fork an agent running ``phalanx <argv>`` with its output in ``log_path``."""
        if not self.alive() or self.proc.stdin is None:
            raise TemplateError("the agent template is not running")
        try:
            self.proc.stdin.write(json.dumps({"argv": list(argv), "log": str(log_path)}).encode() + b"\n")
            self.proc.stdin.flush()
        except OSError as exc:
            raise TemplateError(f"the agent template is gone ({exc})") from None
        answer = self._answer(FORK_TIMEOUT_S)
        if "pid" not in answer:
            raise TemplateError(f"the agent template could not fork: {answer.get('error', answer)}")
        self.forked += 1
        return ForkedProcess(int(answer["pid"]))

    def close(self, timeout_s: float = 5.0) -> None:
        """Close its stdin (it exits), bounded; SIGKILL past ``timeout_s``."""
        if self.proc.stdin is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=timeout_s)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


# ---------------------------------------------------------------- in the template process


def preload() -> None:
    """Import what an agent runs (the ``phalanx`` command line, the agent's process shell and
    its configuration), and nothing that starts a thread or opens a session."""
    import phalanx.cli  # noqa: F401 - the command line the agent runs
    import phalanx.runtime.agent  # noqa: F401 - its loop, Zenoh's module, numpy, msgspec
    import phalanx.runtime.plan  # noqa: F401 - read_agent_config


def run_agent(argv: list[str], log_path: str, launcher_pid: int) -> None:
    """In the forked agent: its own output, parent death, then ``phalanx <argv>``; never returns."""
    code = 1
    try:
        fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        adopt_parent_death({PARENT_ENV: str(launcher_pid)})
        sys.argv = ["phalanx", *argv]
        from phalanx.cli import main  # the command line: loaded already, by preload() in the template

        try:
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException as exc:  # noqa: BLE001 - a forked child must never return into the template
        try:
            os.write(2, f"agent-template child failed: {type(exc).__name__}: {exc}\n".encode())
        except OSError:
            pass
    finally:
        try:
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code)


def fork_agent(argv: list[str], log_path: str, launcher_pid: int) -> int:
    """Fork twice; the agent (the grandchild) is reparented to ``launcher_pid`` (a subreaper)
    once the intermediate process has exited. Returns the agent's pid."""
    read_end, write_end = os.pipe()
    middle = os.fork()
    if middle == 0:  # the intermediate process: the agent, then exit
        try:
            os.close(read_end)
            agent = os.fork()
            if agent == 0:
                os.close(write_end)
                deadline = time.monotonic() + 5.0
                while os.getppid() != launcher_pid and time.monotonic() < deadline:
                    time.sleep(0.001)  # until the intermediate process is gone and we are the launcher's
                run_agent(argv, log_path, launcher_pid)
            os.write(write_end, f"{agent}\n".encode())
        finally:
            os._exit(0)
    os.close(write_end)
    with os.fdopen(read_end, "rb") as r:
        text = r.read().decode().strip()
    os.waitpid(middle, 0)
    if not text.isdigit():
        raise OSError("the intermediate process did not report the agent's pid")
    return int(text)


def serve_template(stdin: IO[bytes], stdout_fd: int) -> int:
    """The template's loop: preload, say ready, fork one agent per request line until stdin
    closes; returns how many agents it forked."""
    launcher = os.getppid()
    t0 = time.monotonic()
    preload()
    gc.collect()
    gc.freeze()  # the imported objects out of the collector's reach: its passes would copy their pages in every agent
    log.info("agent-template ready pid=%d imports_s=%.2f", os.getpid(), time.monotonic() - t0)
    os.write(stdout_fd, b'{"ready": true}\n')
    forked = 0
    for line in stdin:
        try:
            req = json.loads(line)
            argv, log_path = [str(a) for a in req["argv"]], str(req["log"])
            pid = fork_agent(argv, log_path, launcher)
            answer: dict[str, Any] = {"pid": pid}
            forked += 1
            log.info("agent-template forked pid=%d argv=%s", pid, " ".join(argv))
        except (ValueError, KeyError, TypeError, OSError) as exc:
            answer = {"error": f"{type(exc).__name__}: {exc}"}
            log.warning("agent-template refused a request: %s", answer["error"])
        os.write(stdout_fd, json.dumps(answer).encode() + b"\n")
    log.info("agent-template stopped forked=%d", forked)
    return forked
