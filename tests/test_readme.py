"""The README's quick start, run as it is written: its demo command prints the summary the
README shows (same seed, same output)."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def demo_argv() -> list[str]:
    """The arguments of ``phalanx`` in the README's demo command (the line without make)."""
    m = re.search(r"^python3 -m venv .* && \.venv/bin/phalanx (sim [^\n]+)$", README, flags=re.M)
    assert m, "README: no demo command line `... && .venv/bin/phalanx sim ...`"
    return shlex.split(m[1])


def printed_summary() -> list[str]:
    """The summary block the README says the demo prints."""
    m = re.search(r"prints a summary like this.*?\n```\n(.*?)```", README, flags=re.S)
    assert m, "README: no summary block after 'prints a summary like this'"
    return m[1].rstrip("\n").splitlines()


@pytest.mark.multiprocess
def test_the_readme_demo_prints_the_summary_the_readme_shows(tmp_path):
    (tmp_path / "examples").symlink_to(REPO / "examples")  # the command's relative path, from a scratch dir
    done = subprocess.run(
        [sys.executable, "-m", "phalanx", *demo_argv()], cwd=tmp_path, capture_output=True, text=True, timeout=240
    )
    assert done.returncode == 0, done.stderr[-3000:]
    expected = printed_summary()
    assert done.stdout.splitlines()[: len(expected)] == expected, done.stdout
    out = tmp_path / "runs" / "paper_static_calibrated"
    assert (out / "run.mcap").stat().st_size > 0 and (out / "run.report.json").exists()
    assert sorted(p.suffix for p in (out / "figures").iterdir()) and "Traceback" not in done.stderr
