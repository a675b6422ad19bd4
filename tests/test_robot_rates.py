"""Robots ticking at rates of their own: ``robots[].rate_hz`` and ``randomize.rate_spread_hz``,
resolved once, carried by each robot's :class:`AgentConfig`, ticked at by its loop in
``phalanx sim`` and by the agent process ``phalanx up`` starts, and sweepable with ``--set``.
(``tests/runtime/test_sim_and_up_agree.py`` runs a spread of rates in both modes and finds the
same clock lines and jitter streams.)"""

from __future__ import annotations

import hashlib

import msgspec
import numpy as np
import pytest
from typer.testing import CliRunner

from phalanx import api
from phalanx.build import agent_clock, build_agent
from phalanx.cli import app
from phalanx.clock import SimTimebase
from phalanx.errors import ScenarioError
from phalanx.runtime.plan import read_agent_config, write_agent_configs
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import RobotState, scenario_from_json, scenario_to_json
from phalanx.sim.bus import InMemoryBus
from phalanx.sweep.spec import parse_sweep

LATTICE = 'seed = 11\n[formation]\nshape = "lattice"\nrobots = 9\n[agent]\nrate_hz = 7.0\n'

# What this lattice resolved to before robots had rates of their own (the resolved scenario's
# JSON, and its tick phases): a scenario that sets neither field must resolve to exactly that.
LATTICE_JSON_SHA256 = "285184eea8dbf766a03a8102b630c586fe088da6531cef87e8686988e40cf1d7"
LATTICE_TICK_PHASES = [
    0.13547549332739642,
    0.09619462246798724,
    0.10560669629052744,
    0.10597244235361286,
    0.005519847552108357,
    0.11282007349907301,
    0.12882852287062682,
    0.019684481062859836,
    0.022726230918825717,
]


def resolve_text(text: str, overrides=()):
    return resolve(parse_scenario_file(text, "test.toml", list(overrides)), "test.toml")


def without_rates(robot: RobotState) -> dict:
    data = msgspec.to_builtins(robot)
    del data["rate_hz"], data["tick_phase_s"]
    return data


def test_without_the_fields_every_robot_ticks_at_the_fleet_rate_and_nothing_else_changes():
    scn = resolve_text(LATTICE)
    assert [r.rate_hz for r in scn.robots] == [7.0] * 9
    assert [r.tick_phase_s for r in scn.robots] == LATTICE_TICK_PHASES
    data = msgspec.json.decode(scenario_to_json(scn))
    for robot in data["robots"]:
        del robot["rate_hz"]
    assert hashlib.sha256(msgspec.json.encode(data)).hexdigest() == LATTICE_JSON_SHA256


def test_a_spread_draws_each_robots_rate_from_the_seed_and_leaves_every_other_draw_alone():
    plain = resolve_text(LATTICE)
    spread = resolve_text(LATTICE, ["randomize.rate_spread_hz=4"])
    rates = np.array([r.rate_hz for r in spread.robots])
    assert np.all((rates >= 3.0) & (rates <= 11.0))
    assert len(set(rates.tolist())) == 9 and rates.max() - rates.min() > 4.0  # nine rates, spread out
    assert spread == resolve_text(LATTICE, ["randomize.rate_spread_hz=4"])  # the same seed, the same rates
    other = resolve_text(LATTICE.replace("seed = 11", "seed = 12"), ["randomize.rate_spread_hz=4"])
    assert [r.rate_hz for r in other.robots] != rates.tolist()
    assert [without_rates(r) for r in spread.robots] == [without_rates(r) for r in plain.robots]
    # each first tick within its own period: the fleet's phase draw, scaled to the robot's rate
    for p, s in zip(plain.robots, spread.robots):
        assert s.tick_phase_s == pytest.approx(p.tick_phase_s * 7.0 / s.rate_hz, rel=1e-12)
        assert 0 <= s.tick_phase_s < 1.0 / s.rate_hz


def test_a_robots_own_rate_wins_and_leaves_the_others_rates_alone():
    spread = resolve_text(LATTICE, ["randomize.rate_spread_hz=4"])
    one = resolve_text(LATTICE, ["randomize.rate_spread_hz=4", "robots.3.rate_hz=2"])
    assert one.robots[2].rate_hz == 2.0
    assert [r.rate_hz for i, r in enumerate(one.robots) if i != 2] == [
        r.rate_hz for i, r in enumerate(spread.robots) if i != 2
    ]
    pinned = resolve_text(LATTICE + "[[robots]]\nid = 5\nrate_hz = 10.0\ntick_phase_s = 0.01\n")
    assert (pinned.robots[4].rate_hz, pinned.robots[4].tick_phase_s) == (10.0, 0.01)


@pytest.mark.parametrize(
    "overrides, field, fix",
    [
        (["randomize.rate_spread_hz=7"], "randomize.rate_spread_hz", "keep it below agent.rate_hz"),
        (["randomize.rate_spread_hz=-1"], "randomize.rate_spread_hz", "-1 must be at least 0"),
        (["robots.2.rate_hz=0"], "robots.2.rate_hz", "0 must be greater than 0"),
        (["robots.2.rate_hz=nan"], "robots.2.rate_hz", "nan is not a finite number"),
    ],
)
def test_bad_rates_name_the_field_and_the_fix(overrides, field, fix):
    with pytest.raises(ScenarioError) as err:
        resolve_text(LATTICE, overrides)
    assert err.value.field == field
    assert fix in str(err.value)


def test_the_cli_refuses_a_spread_beyond_the_rate_in_one_line_with_status_2():
    result = CliRunner().invoke(app, ["validate", "paper_static_calibrated", "--set", "randomize.rate_spread_hz=5"])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and "Traceback" not in result.output
    assert "randomize.rate_spread_hz: 5 would draw control rates down to 0 Hz" in result.output


def test_a_recording_from_before_robot_rates_reads_back_at_the_fleet_rate():
    scn = resolve_text(LATTICE)
    data = msgspec.json.decode(scenario_to_json(scn))
    for robot in data["robots"]:
        del robot["rate_hz"]
    assert scenario_from_json(msgspec.json.encode(data).decode()) == scn


def test_the_agent_config_up_writes_carries_the_robots_rate_and_its_loop_ticks_at_it(tmp_path):
    """What ``phalanx up`` does for robot K: write its config file; what ``phalanx agent
    --config`` does with it: read it and build the loop (here on a simulated clock)."""
    scn = resolve_text(LATTICE, ["randomize.rate_spread_hz=4", "robots.3.rate_hz=2"])
    paths = write_agent_configs(scn, tmp_path)
    timebase = SimTimebase()
    for r in scn.robots:
        config = read_agent_config(paths[r.id])
        assert config == agent_config(scn, r.id) and config.rate_hz == r.rate_hz
        proc = build_agent(config, InMemoryBus(), agent_clock(config, timebase))
        assert proc.schedule.rate_hz == r.rate_hz
        assert f"rate_hz={r.rate_hz:g} " in proc.clock_line()


def test_in_the_simulator_each_robot_ticks_at_its_own_rate_on_its_own_clock():
    """The report's ticks per second of world time, against ``rate (1 + skew)``: a robot's clock
    runs ``1 + skew`` times as fast as world time."""
    overrides = {
        "sensor": "ideal",
        "agent.rate_hz": 6.0,
        "randomize.rate_spread_hz": 4.0,
        "robots.2.rate_hz": 2.0,
        "robots.4.rate_hz": 10.0,
    }
    scn = api.load("paper_static_calibrated", overrides, seed=5)
    m = api.run(scn, duration=30)
    assert scn.robots[1].rate_hz == 2.0 and scn.robots[3].rate_hz == 10.0
    for robot, row in zip(scn.robots, m.report.per_robot):
        expected = robot.rate_hz * (1 + robot.clock_skew)
        assert row.tick_rate_hz == pytest.approx(expected, rel=0.02), f"robot {robot.id}"
        assert row.on_time_fraction is not None and row.on_time_fraction > 0.9, f"robot {robot.id}"
    assert m.settled


def test_rates_are_sweepable_fields():
    sweep = parse_sweep(
        'scenario = "paper_static_calibrated"\nduration_s = 5\nseeds = 1\n'
        '[set]\nsensor = "ideal"\n"agent.rate_hz" = 6.0\n'
        '[[vary]]\nfield = "randomize.rate_spread_hz"\nvalues = [0.0, 4.0]\n'
        '[[vary]]\nfield = "robots.1.rate_hz"\nvalues = [2.0, 10.0]\n',
        "rates.toml",
    )
    assert [run.values for run in sweep.runs] == [
        {"randomize.rate_spread_hz": s, "robots.1.rate_hz": r} for s in (0.0, 4.0) for r in (2.0, 10.0)
    ]
