"""Figures: what they draw (checked through matplotlib's objects) and the files written."""

from __future__ import annotations

import struct

import msgspec
import numpy as np
import pytest
from matplotlib.patches import Polygon, Rectangle

from phalanx.analysis.figures import LEGEND_MAX, _mean_speeds, make_figures, write_figures
from phalanx.analysis.report import compute_report
from phalanx.errors import InputError
from phalanx.recording import McapRecorder, read_recording
from phalanx.scenario.schema import CircleObstacle, RectangleObstacle, WallObstacle
from phalanx.wire import keys
from phalanx.wire.messages import VelocityCommand
from tests.recording import synthetic

PNG = b"\x89PNG\r\n\x1a\n"
NAMES = [
    "errors_tail.png",
    "errors_head.png",
    "speeds.png",
    "muhat.png",
    "shape_error.png",
    "trajectories.png",
    "centroid_drift.png",
    "motion.png",
]


def _recording(tmp_path, **kw):
    obstacles = [
        CircleObstacle(center_m=(4.0, 1.0), radius_m=0.3),
        RectangleObstacle(center_m=(2.0, 3.0), size_m=(1.0, 0.4), angle_deg=20.0),
        WallObstacle(start_m=(0.0, -1.0), end_m=(5.0, -1.0)),
    ]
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


def _png_size(path):
    data = path.read_bytes()
    return struct.unpack(">II", data[16:24])


@pytest.mark.slow
def test_formats_and_resolution(tmp_path):
    rec = _recording(tmp_path)
    report = compute_report(rec)
    low = write_figures(rec, tmp_path / "low", report, dpi=50)
    high = write_figures(rec, tmp_path / "high", report, dpi=200)
    w_low, h_low = _png_size(low[0])
    w_high, h_high = _png_size(high[0])
    assert w_high == pytest.approx(4 * w_low, rel=0.02) and h_high == pytest.approx(4 * h_low, rel=0.02)
    pdf = write_figures(rec, tmp_path / "pdf", report, fmt="pdf")
    svg = write_figures(rec, tmp_path / "svg", report, fmt="svg")
    assert all(p.suffix == ".pdf" and p.read_bytes().startswith(b"%PDF") for p in pdf)
    assert all(p.suffix == ".svg" and b"<svg" in p.read_bytes()[:1000] for p in svg)
    with pytest.raises(InputError, match="jpeg"):
        write_figures(rec, tmp_path / "x", report, fmt="jpeg")
    with pytest.raises(InputError, match="dpi"):
        write_figures(rec, tmp_path / "x", report, dpi=0)


def _series(ax):
    return [ln for ln in ax.get_lines() if ln.get_gid() == "series"]


def _band(ax):
    """The (ymin, ymax) [data] of the horizontal band drawn across ``ax``, or None."""
    for patch in ax.patches:
        if isinstance(patch, (Polygon, Rectangle)) and "band" in str(patch.get_label()):
            y = (
                patch.get_path().transformed(patch.get_patch_transform()).vertices[:, 1]
                if isinstance(patch, Rectangle)
                else patch.get_xy()[:, 1]
            )
            return float(np.min(y)), float(np.max(y))
    return None


def test_what_the_square_figures_show(tmp_path):
    rec = _recording(tmp_path)
    report = compute_report(rec)
    figs = make_figures(rec, report)
    m = len(rec.scenario.edges)
    errors = figs["errors_tail"].axes[0]
    assert errors.get_xlabel() == "time [s]" and errors.get_ylabel() == "error $e_k$ [mm]"
    assert len(_series(errors)) == m and len(errors.get_legend().get_texts()) == m
    shape_whole, shape_late = figs["shape_error"].axes[:2]
    for ax in (shape_whole, shape_late):
        assert ax.get_yscale() == "linear" and ax.get_ylabel() == "shape error [mm]"
        assert len(_series(ax)) == m
        assert _band(ax) == pytest.approx((-20.0, 20.0))
    lo, hi = shape_late.get_ylim()
    assert lo <= -20 and hi >= 20  # the band is inside the zoomed view, not off it
    # every colour distinct, drawn from a perceptual map
    colors = {
        tuple(np.round(ln.get_color(), 4)) if not isinstance(ln.get_color(), str) else ln.get_color()
        for ln in _series(errors)
    }
    assert len(colors) == m
    drift = figs["centroid_drift"].axes[0]
    labels = [t.get_text() for t in drift.get_legend().get_texts()]
    assert (
        any("measured" in t for t in labels)
        and any("commanded" in t for t in labels)
        and any("drift" in t for t in labels)
    )
    speeds = figs["speeds"].axes[0]
    assert any(ln.get_label() == "commanded centroid speed" for ln in speeds.get_lines())
    mu, mu_err = figs["muhat"].axes[:2]
    assert len(_series(mu)) == m and mu_err.get_ylabel().startswith("$\\hat\\mu_k - \\mu_k$")
    motion = figs["motion"].axes[0]
    assert {"commanded $v_x$", "measured $v_x$"} <= {ln.get_label() for ln in motion.get_lines()}
    for fig in figs.values():
        fig.canvas.draw()
        assert _inside(fig)


def _inside(fig) -> bool:
    """Every axes (with its labels, title, ticks and legend) and every figure legend lies inside
    the canvas: nothing is clipped at the edges."""
    renderer = fig.canvas.get_renderer()
    W, H = fig.canvas.get_width_height()
    boxes = [ax.get_tightbbox(renderer) for ax in fig.axes] + [leg.get_window_extent(renderer) for leg in fig.legends]
    return all(bb.x0 >= -1 and bb.y0 >= -1 and bb.x1 <= W + 1 and bb.y1 <= H + 1 for bb in boxes)


@pytest.fixture(scope="module")
def lattice16(tmp_path_factory):
    from phalanx.scenario.load import load_scenario
    from phalanx.sim.lockstep import run_lockstep

    tmp = tmp_path_factory.mktemp("lat16")
    path = tmp / "lattice.toml"
    path.write_text(
        "\n".join(
            [
                'fleet = "lat"',
                "duration_s = 12.0",
                'sensor = "ideal"',
                "[formation]",
                'shape = "lattice"',
                "robots = 16",
                "[[script]]",
                'action = "translate"',
                "at_s = 6.0",
                "vx_m_s = 0.1",
                "vy_m_s = 0.0",
            ]
        )
    )
    run_lockstep(load_scenario(path), None, tmp / "run.mcap")
    return read_recording(tmp / "run.mcap")


def test_sixteen_robots_get_a_colourbar_not_a_legend_of_thirty_one(lattice16):
    rec = lattice16
    figs = make_figures(rec)
    m = len(rec.scenario.edges)
    assert rec.n == 16 and m > 2 * LEGEND_MAX
    for name in ("errors_tail", "errors_head", "muhat", "shape_error"):
        fig = figs[name]
        main = fig.axes[0]
        assert len(_series(main)) >= m - 1 if name != "muhat" else len(_series(main)) > LEGEND_MAX
        legend = main.get_legend()
        assert legend is None or len(legend.get_texts()) <= 3, name  # only the band / settled marks
        bars = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
        assert len(bars) == 1 and bars[0].get_ylabel() == "edge", name
        colors = {tuple(np.round(ln.get_color(), 4)) for ln in _series(main)}
        assert len(colors) == len(_series(main)), name
    traj = figs["trajectories"]
    assert [ax.get_ylabel() for ax in traj.axes if ax.get_label() == "<colorbar>"] == ["robot"]
    assert traj.axes[0].get_legend() is None and len(traj.legends) == 1
    assert len(traj.legends[0].get_texts()) <= 4  # start, end, centroid, as commanded
    speeds = figs["speeds"]
    assert [ax.get_ylabel() for ax in speeds.axes if ax.get_label() == "<colorbar>"] == ["robot"]
    for fig in figs.values():
        fig.canvas.draw()
        assert _inside(fig)


def test_the_speeds_figure_shows_the_mean_motion_of_pulses_through_the_friction():
    """A robot sent in pulses (1.5 cm/s for one 20 Hz sample in five) moves at 0.3 cm/s on
    average: that is what the speeds figure draws, the 1 s running mean of the velocity, not the
    pulses; a steady velocity is drawn as it is."""
    t = np.arange(200) / 20.0
    v = np.zeros((200, 2, 2))
    v[::5, 0, 0] = 0.015  # robot 1: pulses along x
    v[:, 1] = (0.003, -0.004)  # robot 2: steady 5 mm/s
    tm, s = _mean_speeds(t, v, 1.0)
    assert len(tm) == len(s) == 200 - 20 + 1
    np.testing.assert_allclose(s[:, 0], 0.015 * 4 / 20)  # 4 pulses in every 20 samples
    np.testing.assert_allclose(s[:, 1], 0.005)
    assert tm[0] == pytest.approx(t[9]) and tm[-1] == pytest.approx(t[-11])
