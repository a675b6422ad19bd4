"""write_figures draws non-empty PNGs from a synthetic recording."""

from __future__ import annotations

import msgspec
import pytest

from phalanx.analysis.figures import write_figures
from phalanx.analysis.report import compute_report
from phalanx.errors import InputError
from phalanx.recording import McapRecorder, read_recording
from phalanx.scenario import CircleObstacle, RectangleObstacle, WallObstacle
from phalanx.wire import keys
from phalanx.wire.messages import VelocityCommand
from tests.recording import synthetic

PNG = b"\x89PNG\r\n\x1a\n"
NAMES = ["errors_tail.png", "errors_head.png", "speeds.png", "muhat.png", "shape_error.png",
         "trajectories.png", "centroid_drift.png"]


def _recording(tmp_path, **kw):
    obstacles = [CircleObstacle(center_m=(4.0, 1.0), radius_m=0.3),
                 RectangleObstacle(center_m=(2.0, 3.0), size_m=(1.0, 0.4), angle_deg=20.0),
                 WallObstacle(start_m=(0.0, -1.0), end_m=(5.0, -1.0))]
    scn = msgspec.structs.replace(synthetic.scenario(), obstacles=obstacles)
    run = synthetic.build(scn, scans=False, T=8.0, **kw)
    path = tmp_path / "fig.mcap"
    synthetic.record(path, run)
    return read_recording(path)


def test_figures_are_written_as_png(tmp_path):
    rec = _recording(tmp_path)
    paths = write_figures(rec, tmp_path / "figs")
    assert [p.name for p in paths] == NAMES
    for p in paths:
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, p.name


def test_figures_for_a_run_that_never_settles(tmp_path):
    rec = _recording(tmp_path, settle_at=100.0)
    report = compute_report(rec)
    assert report.settling_time_s is None
    paths = write_figures(rec, tmp_path / "figs", report=report)
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_figures_need_a_scenario(tmp_path):
    path = tmp_path / "bare.mcap"
    with McapRecorder(path, "paper") as rec:
        rec.write(keys.cmd("paper", 1), VelocityCommand(robot=1, seq=0, stamp=0.0, vx=0.0, vy=0.0), 0)
    with pytest.raises(InputError, match="world/meta"):
        write_figures(read_recording(path), tmp_path / "figs")
