"""The process verbs of the one command line, driven with typer's runner: exit codes, no tracebacks."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from phalanx.cli import app

SCENARIO = Path(__file__).resolve().parents[2] / "examples" / "paper_static_calibrated.toml"


def test_fleet_overrides_pick_the_lattice_beyond_four():
    from phalanx.runtime.launcher import fleet_overrides

    assert fleet_overrides(SCENARIO, [], 4) == []
    assert fleet_overrides(SCENARIO, [], 9) == ['formation.shape="lattice"', "formation.robots=9"]
    from phalanx.errors import InputError

    with pytest.raises(InputError, match="at least 3"):
        fleet_overrides(SCENARIO, [], 2)


def test_runtime_commands_turn_input_errors_into_status_2(tmp_path):
    runner = CliRunner()
    res = runner.invoke(
        app, ["agent", "--config", str(tmp_path / "nope.json"), "--credentials", str(tmp_path / "c.json")]
    )
    assert res.exit_code == 2 and "no such file" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["up", "--agents", "2", "--duration", "1"])
    assert res.exit_code == 2 and "at least 3 robots" in res.output
    res = runner.invoke(app, ["operator", "--credentials", str(tmp_path / "c.json"), "translate", "0.1", "0"])
    assert res.exit_code == 2 and "credentials" in res.output
    res = runner.invoke(app, ["router", "--run-dir", str(tmp_path / "rd"), "--print-config"])
    assert res.exit_code == 0 and '"access_control"' in res.output


@pytest.mark.parametrize(
    "argv",
    [
        ["sim", "--duration", "1", "--out", "-p"],
        ["report", str(SCENARIO), "--figures", "-p"],
        ["recover", str(SCENARIO), "--", "-p"],
        ["examples", "--copy", "-p"],
        ["router", "--run-dir", "-p", "--print-config"],
        ["world", "--snapshot", "-p"],
        ["record", "--out", "-p", "--credentials", "c.json"],
        ["up", "--run-dir", "-p"],
        ["up", "--record", "-p"],
    ],
)
def test_a_path_that_looks_like_an_option_is_refused_and_nothing_is_written(tmp_path, monkeypatch, argv):
    """Click hands the word after ``--out`` to it even when it is an option; ``--out -p`` once
    left a recording named ``-p`` in the working directory (and in the repository)."""
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, argv)
    assert res.exit_code == 2, res.output
    assert "'-p' looks like an option, not a path" in res.output and "full path" in res.output
    assert "Traceback" not in res.output
    assert list(tmp_path.iterdir()) == []


def test_a_file_named_like_an_option_is_still_reachable_by_its_full_path(tmp_path):
    res = CliRunner().invoke(app, ["examples", "--copy", str(tmp_path / "-p")])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "-p").iterdir())


def test_print_config_without_a_run_dir_leaves_no_credentials_behind(tmp_path, monkeypatch):
    """``router --print-config`` alone prints a sample config; the run directory it made for it
    (passwords no client could learn) is deleted again."""
    import json
    import tempfile

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    res = CliRunner().invoke(app, ["router", "--print-config"])
    assert res.exit_code == 0, res.output
    printed = json.loads(res.stdout)
    dictionary = Path(printed["transport"]["auth"]["usrpwd"]["dictionary_file"])
    assert scratch in dictionary.parents  # the sample's run directory was made where counted
    assert list(scratch.iterdir()) == []
    assert "give --run-dir" in res.output


def test_a_run_directory_made_from_a_scenario_holds_each_robots_config(tmp_path):
    """A host of agents (docs/DEPLOY.md) needs only its robots' ``agents/agent-K.json``: the
    router writes them when it makes the run directory from a scenario."""
    from phalanx.runtime.plan import read_agent_config, run_agent_config
    from phalanx.scenario.load import load_scenario

    res = CliRunner().invoke(
        app, ["router", "--run-dir", str(tmp_path / "rd"), "--scenario", "paper_static_calibrated", "--print-config"]
    )
    assert res.exit_code == 0, res.output
    scn = load_scenario("paper_static_calibrated")
    for r in scn.robots:
        assert read_agent_config(tmp_path / "rd" / "agents" / f"agent-{r.id}.json") == run_agent_config(scn, r.id)
