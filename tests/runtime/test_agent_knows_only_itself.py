"""Each agent knows only itself: `phalanx agent --config FILE` runs robot K from its own
AgentConfig file with the scenario gone, and an audit of every file the process opens shows
its config and its credentials and nothing of the fleet (no scenario, no other robot's file)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import pytest

from phalanx.runtime import session as runtime_session
from phalanx.runtime.plan import write_agent_configs
from phalanx.scenario.load import load_scenario
from tests.runtime.helpers import REPO, free_port

pytestmark = pytest.mark.multiprocess

AUDIT_HOOK = """
import os, sys
_log = open(os.environ["PHALANX_TEST_OPEN_AUDIT"], "a", buffering=1)
def _hook(event, args):
    if event == "open" and args and isinstance(args[0], (str, bytes, os.PathLike)):
        _log.write(os.fsdecode(args[0]) + "\\n")
sys.addaudithook(_hook)
"""


def test_agent_runs_from_its_config_alone_and_opens_nothing_of_the_fleet(tmp_path, start_router):
    scenario = tmp_path / "scenario" / "square.toml"
    scenario.parent.mkdir()
    shutil.copy(REPO / "examples" / "paper_static_calibrated.toml", scenario)
    scn = load_scenario(scenario)
    run = runtime_session.create_run_dir(
        scn.fleet, [r.id for r in scn.robots], f"tcp/127.0.0.1:{free_port()}", path=tmp_path / "run"
    )
    configs = write_agent_configs(scn, run.path)
    shutil.rmtree(scenario.parent)  # the scenario is gone before the agent starts
    start_router(run)
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(AUDIT_HOOK)
    audit = tmp_path / "opened.txt"
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(hook), str(REPO)]),
        PYTHONUNBUFFERED="1",
        PHALANX_TEST_OPEN_AUDIT=str(audit),
    )
    cred = run.credentials_file("agent-2")
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "phalanx",
            "agent",
            "--config",
            str(configs[2]),
            "--credentials",
            str(cred),
            "--duration",
            "3",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "agent 2 started fleet=paper" in done.stderr and "agent 2 stopped ticks=" in done.stderr
    opened = {os.path.abspath(p) for p in audit.read_text().splitlines()}
    assert str(configs[2]) in opened and str(cred) in opened, "the audit hook saw nothing"
    assert not [p for p in opened if p.endswith(".toml")], "the agent opened a scenario file"
    fleet_files = {p for p in opened if p.startswith(str(tmp_path))} - {str(audit)}
    assert fleet_files == {str(configs[2]), str(cred)}, f"the agent opened more of the run: {sorted(fleet_files)}"
