"""The agent template (phalanx/runtime/template.py): a forked agent is a child of the process
that asked for it (not of the template), runs the ``phalanx`` command line it was given with its
own log, and reports its exit status, a signal's included, as a spawned child does."""

from __future__ import annotations

import os
import signal
import socket
import sys

import pytest

from phalanx.runtime.template import AgentTemplate

pytestmark = pytest.mark.multiprocess

COMMAND = [sys.executable, "-m", "phalanx"]


def parent_of(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_forked_command_runs_with_its_own_log_and_exit_status(tmp_path):
    template = AgentTemplate(COMMAND, tmp_path / "template.log", dict(os.environ))
    try:
        ok = template.fork(["--version"], tmp_path / "version.log")
        assert ok.wait(timeout=30) == 0
        assert (tmp_path / "version.log").read_text().startswith("phalanx ")
        bad = template.fork(
            ["agent", "--config", str(tmp_path / "nope.json"), "--credentials", "c.json"], tmp_path / "bad.log"
        )
        assert bad.wait(timeout=30) == 2
        text = (tmp_path / "bad.log").read_text()
        assert "--config" in text and "no such file" in text and "Traceback" not in text
        assert len({ok.pid, bad.pid, template.pid}) == 3
    finally:
        template.close()
    assert "forked=2" in (tmp_path / "template.log").read_text()


def test_a_forked_process_is_our_child_outlives_the_template_and_reports_a_signal(tmp_path):
    template = AgentTemplate(COMMAND, tmp_path / "template.log", dict(os.environ))
    port = free_port()
    argv = ["router", "--run-dir", str(tmp_path / "run"), "--endpoint", f"tcp/127.0.0.1:{port}"]
    child = None
    try:
        child = template.fork(argv, tmp_path / "router.log")
        assert parent_of(child.pid) == os.getpid()
        template.close()
        assert child.poll() is None  # the template is gone, its fork is not: it is ours
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=10) == -signal.SIGKILL
    finally:
        if child is not None and child.poll() is None:
            os.kill(child.pid, signal.SIGKILL)
            child.wait(timeout=10)
        template.close()
