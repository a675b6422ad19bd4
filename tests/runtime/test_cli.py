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
