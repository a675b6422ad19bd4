"""``phalanx sim --agents N``: the fleet ``phalanx up --agents N`` would run, lock-stepped."""

from __future__ import annotations

import json
import sys

import pytest

from phalanx.cli import main
from phalanx.runtime.launcher import resolve_fleet


def _run(argv: list[str], monkeypatch, capsys) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["phalanx", *argv])
    with pytest.raises(SystemExit) as done:
        main()
    out = capsys.readouterr()
    return int(done.value.code or 0), out.out, out.err


@pytest.mark.multiprocess  # on more than one core the recording is written by a process of its own
def test_sim_agents_runs_the_lattice_up_would_start(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run.mcap"
    argv = ["-q", "sim", "--agents", "9", "--sensor", "ideal", "--duration", "2", "--no-figures", "--out", str(out)]
    code, stdout, err = _run([*argv, "--json"], monkeypatch, capsys)
    assert code == 0, err
    report = json.loads(stdout)
    up = resolve_fleet(None, ['sensor="ideal"'], 9)[1]
    assert (report["robots"], report["shape"]) == (9, up.formation.shape + "9") == (up.n, "lattice9")


def test_sim_agents_below_three_is_refused_in_one_line(tmp_path, monkeypatch, capsys):
    code, out, err = _run(["-q", "sim", "--agents", "2", "--out", str(tmp_path / "x.mcap")], monkeypatch, capsys)
    assert code == 2 and "Traceback" not in err
    assert err.strip().splitlines()[-1] == "error: --agents 2: a rigid formation in the plane needs at least 3 robots"
