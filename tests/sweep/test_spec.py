"""Sweep files: expansion into runs, seeds, and errors that name the field and the fix."""

from __future__ import annotations

import numpy as np
import pytest

from phalanx.errors import InputError
from phalanx.sweep.spec import parse_sweep, sweep_names

BASE = 'scenario = "paper_static_calibrated"\nduration_s = 2\n'
SET = '[set]\nsensor = "ideal"\n'


def test_points_are_the_product_of_the_varied_entries_and_every_point_runs_each_seed():
    sweep = parse_sweep(
        BASE
        + "seeds = 3\n"
        + SET
        + '[[vary]]\nfield = "gains.kappa"\nvalues = [0.5, 1.0]\n'
        + '[[vary]]\nfield = "network.scan.delay_s"\nrange = { start = 0.0, stop = 0.4, num = 5 }\n'
    )
    assert sweep.fields == ["gains.kappa", "network.scan.delay_s"]
    assert len(sweep.runs) == 2 * 5 * 3
    assert [r.run for r in sweep.runs] == list(range(30))
    first = sweep.runs[0].values, sweep.runs[3].values, sweep.runs[15].values
    assert first == (
        {"gains.kappa": 0.5, "network.scan.delay_s": 0.0},
        {"gains.kappa": 0.5, "network.scan.delay_s": 0.1},
        {"gains.kappa": 1.0, "network.scan.delay_s": 0.0},
    )
    seeds = {r.point: [] for r in sweep.runs}
    for r in sweep.runs:
        seeds[r.point].append(r.seed)
    assert all(s == seeds[0] for s in seeds.values()) and len(set(seeds[0])) == 3  # common random numbers
    assert sweep.overrides(sweep.runs[3]) == {"sensor": "ideal", "gains.kappa": 0.5, "network.scan.delay_s": 0.1}


def test_the_same_file_gives_the_same_runs_and_another_seed_other_seeds():
    text = (
        BASE
        + "seeds = 2\n"
        + SET
        + '[[vary]]\nfield = "randomize.clock_skew"\nrandom = { low = 0.0, high = 0.1, draws = 4 }\n'
    )
    a, b = parse_sweep(text), parse_sweep(text)
    assert a.runs == b.runs
    c = parse_sweep("seed = 9\n" + text)
    assert [r.seed for r in c.runs] != [r.seed for r in a.runs]
    draws = [r.values["randomize.clock_skew"] for r in a.runs]
    assert all(0 <= x < 0.1 for x in draws) and len(set(draws)) == 4


def test_log_ranges_fields_together_and_explicit_seeds():
    sweep = parse_sweep(
        BASE
        + "seeds = [4, 8]\n"
        + SET
        + '[[vary]]\nfield = "gains.c"\nrange = { start = 0.1, stop = 10.0, num = 3, log = true }\n'
        + '[[vary]]\nfields = ["formation.shape", "formation.robots"]\nvalues = [["lattice", 4], ["lattice", 9]]\n'
    )
    assert np.allclose(sorted({r.values["gains.c"] for r in sweep.runs}), [0.1, 1.0, 10.0])
    assert {(r.values["formation.shape"], r.values["formation.robots"]) for r in sweep.runs} == {
        ("lattice", 4),
        ("lattice", 9),
    }
    assert {r.seed for r in sweep.runs} == {4, 8} and len(sweep.runs) == 3 * 2 * 2


@pytest.mark.parametrize(
    "extra, expected",
    [
        ('[[vary]]\nfield = "gains.kapa"\nvalues = [1.0]\n', "gains.kapa"),
        ('[[vary]]\nfield = "gains.kappa"\nvalues = [-1.0]\n', "gains.kappa"),
        ('[[vary]]\nfield = "gains.kappa"\nvalues = [1.0]\nrange = { start = 1, stop = 2, num = 2 }\n', "exactly one"),
        (
            '[[vary]]\nfield = "gains.kappa"\nrange = { start = 1, stop = 2, num = 0 }\n',
            r"vary\[0\]\.range\.num: 0 must be between 1 and 10000; give",
        ),
        ('[[vary]]\nfield = "sensor"\nvalues = ["lidar"]\n', "set twice"),
        ("seeds = 0\n", "seeds"),
        ("bogus = 1\n", "bogus"),
    ],
)
def test_a_bad_sweep_file_names_the_field(extra, expected):
    with pytest.raises(InputError, match=expected):
        top, vary = (extra, "") if not extra.startswith("[[") else ("", extra)
        parse_sweep(BASE + top + SET + vary, "bad.toml")


def test_a_missing_base_scenario_is_named():
    with pytest.raises(InputError, match="no packaged example has that name"):
        parse_sweep('scenario = "no_such_scenario"\n', "bad.toml")


def test_the_packaged_sweeps_parse():
    assert sweep_names()
    from phalanx.sweep.spec import load_sweep

    for name in sweep_names():
        assert load_sweep(name).runs
