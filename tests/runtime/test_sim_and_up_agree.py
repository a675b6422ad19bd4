"""One scenario, 10 s in ``phalanx sim`` and 10 s under ``phalanx up`` (real processes, a real
router), compared on what the seed and the script fix, whatever the host:

- every robot's clock parameters (offset, skew, rate, tick phase, jitter and its first draw), as
  the agent states them at start-up and the simulator at debug level, each robot at a rate of
  its own (``randomize.rate_spread_hz``);
- every robot's tick-jitter stream (``Telemetry.tick_jitter``, tick by tick);
- the world's noise: the robots stand still (the floor's dead-zone is above any command), so a
  scan's ranges depend only on the world's noise stream, and robot K's scans of the same
  ``seq`` are byte for byte the same in both recordings;
- the script's command times: the same changes at the same script times, sent on world time
  (never before their time, and before the next one is due).
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from phalanx.recording.segment_io import stream_messages
from phalanx.wire.messages import Scan, Telemetry
from tests.runtime.helpers import free_port

pytestmark = pytest.mark.multiprocess

REPO = Path(__file__).resolve().parents[2]
ROBOTS = (1, 2, 3, 4)
SCRIPT_TIMES = [2.5, 6.0]
CLOCK = re.compile(r"agent (\d+) (?:started .*?)?(clock_offset_s=\S+ .*first_jitter_s=\S+)")
CHANGE = re.compile(r"operator script change at_s=(\S+) world_s=(\S+) label=(.*)")


def still_scenario(path: Path) -> Path:
    """The paper's calibrated square for 10 s with a two-step script; nothing moves (the open-loop
    base with a dead-zone of 1 m/s under the paper's robots, which send plain commands)."""
    text = (REPO / "examples" / "paper_static_calibrated.toml").read_text()
    text = text.replace("friction_deadzone_m_s = 0.015", "friction_deadzone_m_s = 1.0")
    assert "friction_deadzone_m_s = 1.0" in text
    text += "".join(
        f'\n[[script]]\naction = "{a}"\nat_s = {t}\n{extra}'
        for a, t, extra in [
            ("translate", SCRIPT_TIMES[0], "vx_m_s = 0.05\nvy_m_s = 0.0\n"),
            ("stop", SCRIPT_TIMES[1], ""),
        ]
    )
    path.write_text(text)
    return path


def run(argv: list[str], log: Path, timeout_s: float) -> str:
    with open(log, "wb") as out:
        done = subprocess.run(
            [sys.executable, "-m", "phalanx", *argv], stdout=out, stderr=subprocess.STDOUT, cwd=REPO, timeout=timeout_s
        )
    text = log.read_text(errors="replace")
    assert done.returncode == 0, text[-3000:]
    return text


def clocks(text: str) -> dict[int, str]:
    return {int(m[1]): m[2] for m in CLOCK.finditer(text)}


def changes(text: str) -> list[tuple[float, float, str]]:
    return [(float(m[1]), float(m[2]), m[3].strip()) for m in CHANGE.finditer(text)]


def recorded(path: Path) -> tuple[dict[int, dict[int, float]], dict[int, dict[int, Scan]], list]:
    """Per robot: tick -> tick_jitter, scan seq -> scan; and every truth message."""
    jitter: dict[int, dict[int, float]] = {r: {} for r in ROBOTS}
    scans: dict[int, dict[int, Scan]] = {r: {} for r in ROBOTS}
    truths = []
    for m in stream_messages(path):
        msg = m.message
        if isinstance(msg, Telemetry):
            jitter[msg.robot][msg.tick] = msg.tick_jitter
        elif isinstance(msg, Scan):
            scans[msg.robot][msg.seq] = msg
        elif m.topic.endswith("/truth"):
            truths.append(msg)
    return jitter, scans, truths


def test_a_seed_gives_the_same_clocks_noise_and_script_times_in_sim_and_up(tmp_path):
    scenario = still_scenario(tmp_path / "still.toml")
    # every robot at a rate of its own (4 to 6 Hz, so each has 40 ticks in 10 s at least), drawn
    # from the seed in both modes
    paper = ["--set", "agent.profile=paper", "--set", 'world.base="deadzone"', "--set", "randomize.rate_spread_hz=1"]
    sim_log = run(
        ["-v", "sim", str(scenario), *paper, "--scans", "--out", str(tmp_path / "sim.mcap")], tmp_path / "sim.log", 120
    )
    run_dir = tmp_path / "run"
    up_argv = ["up", str(scenario), *paper, "--duration", "10", "--port", str(free_port()), "--run-dir", str(run_dir)]
    run(up_argv, tmp_path / "up.log", 180)

    sim_clocks = clocks(sim_log)
    up_clocks = {r: clocks((run_dir / "logs" / f"agent-{r}.log").read_text())[r] for r in ROBOTS}
    assert sorted(sim_clocks) == list(ROBOTS)
    assert up_clocks == sim_clocks
    rates = {re.search(r"rate_hz=(\S+)", line)[1] for line in sim_clocks.values()}
    assert len(rates) == len(ROBOTS), f"the robots' rates are not their own: {rates}"

    sim_jitter, sim_scans, sim_truth = recorded(tmp_path / "sim.mcap")
    up_jitter, up_scans, up_truth = recorded(run_dir / "run.mcap")
    assert sim_truth[0].positions == sim_truth[-1].positions == up_truth[-1].positions  # nothing moved
    for r in ROBOTS:
        ticks = sorted(set(sim_jitter[r]) & set(up_jitter[r]))
        assert len(ticks) >= 20, f"robot {r}: only {len(ticks)} ticks in both recordings"
        assert [up_jitter[r][k] for k in ticks] == [sim_jitter[r][k] for k in ticks], f"robot {r}'s jitter"
        assert len(set(sim_jitter[r].values())) > 10  # a stream, not a constant
        seqs = sorted(set(sim_scans[r]) & set(up_scans[r]))
        assert len(seqs) >= 20, f"robot {r}: only {len(seqs)} scans in both recordings"
        for seq in seqs:
            a, b = sim_scans[r][seq], up_scans[r][seq]
            assert (a.stamp, a.ranges) == (b.stamp, b.ranges), f"robot {r}'s scan {seq}"

    sim_changes = changes(sim_log)
    up_changes = changes((run_dir / "logs" / "operator.log").read_text())
    assert [(t, label) for t, _, label in sim_changes] == [(t, label) for t, _, label in up_changes]
    assert [t for t, _, _ in sim_changes] == SCRIPT_TIMES
    assert all(sent == t for t, sent, _ in sim_changes)
    due = [*SCRIPT_TIMES[1:], float("inf")]
    for (t, sent, label), next_due in zip(up_changes, due):
        assert t <= sent < next_due, f"{label}: due at {t} s of world time, sent at {sent} s"
