"""Scenario files: typed decoding, overrides, seeded defaults, and errors that name the fix."""

import math
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.errors import ScenarioError
from phalanx.scenario.agent_config import agent_config
from phalanx.scenario.examples import example_names
from phalanx.scenario.load import load_scenario
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import ScenarioFile


def resolve_text(text: str, overrides=()):
    return resolve(parse_scenario_file(text, "test.toml", list(overrides)), "test.toml")


@pytest.mark.parametrize("name", example_names())
def test_every_example_resolves(name):
    scn = load_scenario(name)
    assert scn.n >= 3
    assert len(scn.estimates) == len(scn.edges)


def test_paper_square_graph_and_assignment():
    scn = load_scenario("paper_static_calibrated")
    assert scn.edges == [(1, 2), (2, 3), (2, 4), (1, 4), (3, 4)]
    np.testing.assert_allclose(scn.distances_m, [1, 1, math.sqrt(2), 1, 1])
    assert [r.range_bias_m for r in scn.robots] == [0.003, -0.003, 0.001, 0.00235]


def test_seeded_defaults_are_reproducible_and_independent_per_field():
    a = resolve_text("seed = 3")
    b = resolve_text("seed = 3")
    c = resolve_text("seed = 4")
    assert a == b
    assert a.robots[0].range_bias_m != c.robots[0].range_bias_m
    # setting one robot's field leaves the other robots' draws alone
    d = resolve_text("seed = 3\n[[robots]]\nid = 2\nrange_bias_m = 0.001")
    assert d.robots[1].range_bias_m == 0.001
    assert d.robots[0] == a.robots[0] and d.robots[2] == a.robots[2]


def test_overrides_reach_nested_fields_and_robots_by_id():
    scn = resolve_text("", ["gains.c=0.5", "world.lidar.beams=720", "robots.3.range_bias_m=-0.004", 'sensor="ideal"'])
    assert scn.gains.c == 0.5 and scn.world.lidar.beams == 720 and scn.sensor == "ideal"
    assert scn.robots[2].range_bias_m == -0.004


def test_agent_config_holds_only_the_robots_own_knowledge():
    scn = load_scenario("paper_static_calibrated")
    cfg = agent_config(scn, 4)
    assert cfg.neighbors == [2, 1, 3]
    assert cfg.estimates == [False, False, True]  # robot 4 controls 2-4 and 1-4, estimates 3-4
    fields = set(cfg.__struct_fields__)
    assert not fields & {"range_bias_m", "range_scale_error", "position_m", "heading_rad", "robots"}


def test_lattice_and_polygon_scale_up():
    assert resolve_text('[formation]\nshape = "lattice"\nrobots = 16').n == 16
    assert resolve_text('[formation]\nshape = "polygon"\nrobots = 7').n == 7


def test_custom_shape_from_distances_only():
    text = '[formation]\nshape = "custom"\nedges = [[1, 2], [2, 3], [1, 3]]\ndistances_m = [1.0, 1.0, 1.0]'
    scn = resolve_text(text)
    p = np.asarray(scn.shape_m)
    assert np.linalg.norm(p[0] - p[1]) == pytest.approx(1.0)


BAD = [
    ("[gains]\nkapa = 1.0", "gains.kapa", "valid fields here are: kappa, c"),
    ("[gains]\nc = nan", "gains.c", "not a finite number"),
    (
        '[formation]\nshape = "custom"\npositions_m = [[0,0],[1,0],[1,1],[0,1]]\nedges = [[1,2],[2,3],[3,4],[1,4]]',
        "formation",
        "not infinitesimally rigid",
    ),
    (
        '[formation]\nshape = "custom"\npositions_m = [[0,0],[1,0],[0,1]]\nedges = [[1,2],[2,5],[1,3]]',
        "formation.edges[1]",
        "robot 5 is not in the fleet (robots 1-3)",
    ),
    (
        '[formation]\nshape = "custom"\nedges = [[1,2],[2,3],[1,3]]\ndistances_m = [1.0, -1.0, 1.0]',
        "formation.distances_m[1]",
        "-1.0 must be greater than 0",
    ),
    ("[[robots]]\nid = 9", "robots[0].id", "robot 9 is not in the fleet (robots 1-4)"),
    (
        '[estimators]\nmode = "explicit"\nassignment = [{edge=[1,2], by=[1]}, {edge=[2,3], by=[2]}, {edge=[2,4], by=[2]}, {edge=[1,4], by=[1]}, {edge=[3,4], by=[3]}]',
        "estimators",
        "robot 4 controls 3 edges",
    ),
    ('[estimators]\nmode = "sometimes"', "estimators.mode", '"sometimes" is not one of: auto, explicit, off'),
    (
        '[world.lidar]\nbeams = "many"',
        "world.lidar.beams",
        '"many" is a string, not an integer; write e.g. beams = 360',
    ),
    ("[world.lidar]\nbeams = 2", "world.lidar.beams", "2 must be at least 8 (default 360); the paper's LIDAR has 360"),
    ("duration_s = -5", "duration_s", "-5 must be greater than 0 (default 60.0)"),
    (
        "[[robots]]\nid = 2\nclock_skew = -0.7",
        "robots.2.clock_skew",
        "-0.7 must be greater than -0.5; -0.5 or less would stop",
    ),
    ("[[robots]]\nid = 0", "robots[0].id", "0 must be at least 1"),
    ("[[robots]]\nrange_bias_m = 0.1", "robots[0].id", "missing; robots[0] needs id = 1"),
    (
        "[[robots]]\nid = 3\nposition_m = [1.0]",
        "robots.3.position_m",
        "[1.0] has 1 entry, not 2; write e.g. position_m = [0.0, 0.0]",
    ),
    ("[[robots]]\nid = 3\nguess_error_m = inf", "robots.3.guess_error_m", "inf is not a finite number"),
    ('[[obstacles]]\ntype = "blob"', "obstacles[0].type", '"blob" is not one of: circle, rectangle, wall'),
    (
        '[[obstacles]]\ntype = "rectangle"\ncenter_m = [0, 0]\nsize_m = [1, 0]',
        "obstacles[0].size_m[1]",
        "0 must be greater than 0",
    ),
    (
        '[[obstacles]]\ntype = "wall"\nstart_m = [0, 0]',
        "obstacles[0].end_m",
        "missing; obstacles[0] needs end_m = [0.0, 0.0]",
    ),
    (
        '[[script]]\naction = "stop"\nat_s = 5\n[[script]]\naction = "stop"\nat_s = 2',
        "script[1].at_s",
        "list script steps in time order",
    ),
    ("world = 3", "world", "3 is an integer, not a table; write its fields under [world]"),
    ("robots = 5", "robots", "5 is an integer, not an array of tables; write [[robots]] tables"),
    ('fleet = "my fleet"', "fleet", '"my fleet" is not allowed here; use letters, digits, - and _ only'),
    ("[world.lidar]\nmin_range_m = 7.0", "world.lidar.min_range_m", "7.0 is not below max_range_m (6.0)"),
    ("[agent]\nfriction_compensation_m_s = -0.01", "agent.friction_compensation_m_s", "-0.01 must be at least 0"),
    ('[agent]\nprofile = "fast"', "agent.profile", "phalanx"),
]


@pytest.mark.parametrize("text, field, fix", BAD, ids=[b[1] for b in BAD])
def test_bad_scenarios_name_the_field_and_the_fix(text, field, fix):
    with pytest.raises(ScenarioError) as err:
        resolve_text(text)
    assert err.value.field == field
    assert fix in str(err.value)


@pytest.mark.parametrize("text, field, fix", BAD[:4], ids=[b[1] for b in BAD[:4]])
def test_cli_exits_2_with_one_message_and_no_traceback(tmp_path, text, field, fix):
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    result = CliRunner().invoke(app, ["validate", str(bad)])
    assert result.exit_code == 2
    out = result.output
    assert field in out and fix in out
    assert "Traceback" not in out


@pytest.mark.multiprocess
def test_console_script_exit_status_for_a_typo(tmp_path):
    bad = tmp_path / "typo.toml"
    bad.write_text("[world]\nmax_sped_m_s = 2\n")
    proc = subprocess.run(
        [sys.executable, "-m", "phalanx", "sim", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert "world.max_sped_m_s" in proc.stderr and "max_speed_m_s" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_scenario_round_trips_through_json():
    from phalanx.scenario.schema import scenario_from_json, scenario_to_json

    scn = load_scenario("paper_office_motion")
    assert scenario_from_json(scenario_to_json(scn)) == scn


def test_default_file_struct_is_the_paper_square():
    scn = resolve(ScenarioFile())
    assert scn.shape_name == "square" and scn.n == 4
