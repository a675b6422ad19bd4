"""The root's options (``-q``, ``-v``, ``--log-level``, ``--version``) work after the verb as well
as before it, through ``phalanx.cli.main`` (the real entry point) in this process."""

from __future__ import annotations

import json
import logging
import sys
from importlib.metadata import version

import pytest

from phalanx.cli import main
from phalanx.cli.root import hoist_global_options


def _run(argv, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["phalanx", *argv])
    with pytest.raises(SystemExit) as done:
        main()
    out = capsys.readouterr()
    return int(done.value.code or 0), out.out, out.err


@pytest.mark.parametrize(
    ("where", "flags", "level"),
    [
        ("before", ["-q"], logging.WARNING),
        ("after", ["-q"], logging.WARNING),
        ("after", ["--quiet"], logging.WARNING),
        ("after", ["-v"], logging.DEBUG),
        ("between", ["-v"], logging.DEBUG),
        ("after", ["--log-level", "error"], logging.ERROR),
        ("after", ["--log-level=warning"], logging.WARNING),
        ("after", [], logging.INFO),
    ],
)
def test_log_options_work_before_and_after_the_verb(where, flags, level, monkeypatch, capsys):
    verb = ["validate", "paper_static_calibrated", "--json"]
    argv = {"before": [*flags, *verb], "after": [*verb, *flags], "between": [*verb[:2], *flags, *verb[2:]]}[where]
    logging.getLogger().setLevel(logging.CRITICAL)  # what the verb's run must change
    code, out, err = _run(argv, monkeypatch, capsys)
    assert code == 0, err
    assert json.loads(out)["ok"] is True  # the verb itself ran as usual
    assert logging.getLogger().getEffectiveLevel() == level


def test_version_after_a_verb(monkeypatch, capsys):
    code, out, _ = _run(["info", "--version"], monkeypatch, capsys)
    assert code == 0 and out.strip() == f"phalanx {version('phalanx')}"


def test_a_value_that_looks_like_a_root_option_stays_the_options_and_is_judged_there(monkeypatch, capsys):
    code, _, err = _run(["sim", "--out", "-q"], monkeypatch, capsys)
    assert code == 2 and "'-q' looks like an option, not a path; give --out a path" in err


@pytest.mark.parametrize(
    ("argv", "hoisted"),
    [
        (["sim", "x.toml", "-q"], ["-q", "sim", "x.toml"]),
        (["operator", "translate", "0.1", "0", "-v"], ["-v", "operator", "translate", "0.1", "0"]),
        (["up", "--log-level", "debug", "--agents", "4"], ["--log-level", "debug", "up", "--agents", "4"]),
        (["sim", "--set", "-q"], ["sim", "--set", "-q"]),
        (["sim", "--", "-q"], ["sim", "--", "-q"]),
        (["-q", "sim"], ["-q", "sim"]),
    ],
)
def test_hoisting(argv, hoisted):
    assert hoist_global_options(argv) == hoisted
