"""The cockpit in a real browser against real processes: a fleet from the launcher, `phalanx view`.

A module-scoped fleet (router, recorder, world, keeper, four agents: the paper's square) and a
`phalanx view` with the view's and the operator's credentials; headless Chromium opens the
page. Truth is checked from a separate read-only session (the recorder's role). Each test saves
a screenshot in its tmp dir.
"""

from __future__ import annotations

import math
import re
import sys
import threading
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np
import pytest

from phalanx.runtime import session as runtime_session
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind
from phalanx.wire.messages import unpack_f32
from tests.runtime.helpers import free_port, wait_until
from tests.view.conftest import start_view, stop_view

pytestmark = [pytest.mark.multiprocess, pytest.mark.browser]

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
PHALANX = [sys.executable, "-m", "phalanx"]


class TruthLog:
    """Truth samples by stamp, from a read-only session."""

    def __init__(self, fleet: str):
        self.decoder = decoder_for_kind("truth", fleet)
        self.by_stamp: OrderedDict[float, np.ndarray] = OrderedDict()
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        msg = self.decoder.decode_sample(sample)
        if msg is None:
            return
        with self.lock:
            self.by_stamp[round(msg.stamp, 3)] = unpack_f32(msg.positions).reshape(-1, 2)
            while len(self.by_stamp) > 2000:
                self.by_stamp.popitem(last=False)

    def latest(self) -> np.ndarray:
        with self.lock:
            return next(reversed(self.by_stamp.values()))

    def at(self, stamp: float) -> np.ndarray | None:
        with self.lock:
            return self.by_stamp.get(round(stamp, 3))

    def last_stamp(self) -> float:
        with self.lock:
            return next(reversed(self.by_stamp)) if self.by_stamp else -1.0

    def between(self, t_from: float, t_to: float) -> list[tuple[float, np.ndarray]]:
        """The samples with world stamps in [t_from, t_to] [s]."""
        with self.lock:
            return [(t, p) for t, p in self.by_stamp.items() if t_from <= t <= t_to]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from phalanx.runtime.launcher import Fleet

    tmp = tmp_path_factory.mktemp("view")
    fleet = Fleet(SCENARIO, [], port=free_port(), run_dir=tmp / "run", include_scans=False, play_script=False)
    proc = watcher = None
    try:
        fleet.start()
        with runtime_session.open_client(fleet.creds("status"), connect_timeout_ms=5000) as session:
            truth = TruthLog(fleet.scenario.fleet)
            session.declare_subscriber(keys.truth(fleet.scenario.fleet), truth)
            proc, url = start_view(
                [
                    *PHALANX,
                    "view",
                    "--credentials",
                    fleet.creds("view"),
                    "--operator-credentials",
                    fleet.creds("operator"),
                    "--port",
                    str(free_port()),
                    "--no-scans",
                ],
                tmp / "view.log",
            )
            watcher, watch_url = start_view(
                [*PHALANX, "view", "--credentials", fleet.creds("view"), "--port", str(free_port())],
                tmp / "view-only.log",
            )
            deadline = time.monotonic() + 30
            while not truth.by_stamp and time.monotonic() < deadline:
                time.sleep(0.2)
            assert truth.by_stamp, "no truth from the world within 30 s"
            # agents up and publishing telemetry, each with the keeper's stop in force
            in_force = InForce(fleet.scenario.fleet)
            session.declare_subscriber(keys.telemetry(fleet.scenario.fleet, "*"), in_force)
            robots = [r.id for r in fleet.scenario.robots]
            assert wait_until(lambda: in_force.robots() >= set(robots), 60.0, 0.1), in_force.robots()
            yield {"fleet": fleet, "url": url, "watch_url": watch_url, "truth": truth, "tmp": tmp}
    finally:
        for p in (proc, watcher):
            if p is not None:
                stop_view(p)
        fleet.stop()


@pytest.fixture
def page(browser, live):
    ctx = browser.new_context(viewport={"width": 1400, "height": 820}, bypass_csp=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    yield pg
    ctx.close()
    assert not errors, f"the page raised: {errors}"


def page_robots(pg) -> list[dict]:
    return pg.evaluate("window.phalanx.frame ? window.phalanx.frame.robots : []")


def test_page_shows_every_robot_within_5_s(live, page, tmp_path):
    n = live["fleet"].scenario.n
    t0 = time.monotonic()
    page.goto(live["url"])
    page.wait_for_function(
        f"window.phalanx.frame && window.phalanx.frame.robots.filter(r => r.x != null && r.tracked != null).length === {n}",
        timeout=5000,
    )
    elapsed = time.monotonic() - t0
    page.wait_for_timeout(1500)
    page.screenshot(path=str(tmp_path / "cockpit.png"))
    rows = page.locator("#robots tbody tr").count()
    assert rows == n
    assert page.locator("#viewonly").is_hidden(), "with operator credentials the page must offer the joystick"
    assert page.locator("#replaybar").is_hidden(), "a live fleet has no replay controls"
    assert page.locator("#replaybar").bounding_box() is None  # not laid out at all (display: none)
    assert elapsed < 5.0
    assert page.locator("#verdict").inner_text().strip().lower() in ("ok", "degraded")


def test_page_positions_match_world_truth_within_1_cm(live, page):
    page.goto(live["url"])
    page.wait_for_function("window.phalanx.frame && window.phalanx.frame.t != null", timeout=15000)
    compared = 0
    worst = 0.0
    deadline = time.monotonic() + 10
    while compared < 10 and time.monotonic() < deadline:
        f = page.evaluate("({t: window.phalanx.frame.t, robots: window.phalanx.frame.robots})")
        truth = live["truth"].at(f["t"])
        if truth is not None:
            shown = np.array([[r["x"], r["y"]] for r in f["robots"]])
            worst = max(worst, float(np.max(np.linalg.norm(shown - truth, axis=1))))
            compared += 1
        page.wait_for_timeout(150)
    assert compared >= 5, f"only {compared} page frames matched a truth stamp heard by the test"
    assert worst < 0.01, f"page positions differ from truth by up to {worst * 100:.2f} cm"


class InForce:
    """The robots whose telemetry reports an operator command in force (from a read-only session)."""

    def __init__(self, fleet: str):
        self.decoder = decoder_for_kind("telemetry", fleet)
        self._robots: set[int] = set()
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        msg = self.decoder.decode_sample(sample)
        if msg is not None and msg.operator_seq >= 0:
            with self.lock:
                self._robots.add(msg.robot)

    def robots(self) -> set[int]:
        with self.lock:
            return set(self._robots)


def wait_for_world_time(truth: TruthLog, stamp: float, bound_s: float = 60.0) -> None:
    """Wait (bounded, wall time) until the truth heard reaches world time ``stamp`` [s]."""
    assert wait_until(lambda: truth.last_stamp() >= stamp, bound_s), (
        f"the world's truth never reached t={stamp:.1f} s (last heard {truth.last_stamp():.1f} s)"
    )


def centroid(truth: TruthLog) -> np.ndarray:
    return truth.latest().mean(axis=0)


def test_joystick_drag_moves_the_centroid_that_way_and_release_stops_it(live, page, tmp_path):
    truth = live["truth"]
    page.goto(live["url"])
    page.wait_for_function("window.phalanx.frame && window.phalanx.frame.command", timeout=15000)
    p = truth.latest()
    shape_x = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])  # robot 1 -> 2 is the square's +x side
    box = page.locator("#stick").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    c0 = centroid(truth)
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + box["width"] / 2, cy, steps=8)  # full right: +x in the shape's frame
    held_from = truth.last_stamp()
    wait_for_world_time(truth, held_from + 5.0)  # 5 s held, on the world's clock
    page.screenshot(path=str(tmp_path / "joystick-held.png"))
    c1 = centroid(truth)
    sent = page.evaluate("window.phalanx.frame.command")
    page.mouse.up()
    released = truth.last_stamp()
    wait_for_world_time(truth, released + 2.5)
    c2 = centroid(truth)
    wait_for_world_time(truth, released + 4.5)
    c3 = centroid(truth)
    page.screenshot(path=str(tmp_path / "joystick-released.png"))
    moved = c1 - c0
    assert sent["sent_label"].startswith("drive 0.15 0"), sent  # full deflection: limits.max_speed_m_s
    assert float(moved @ shape_x) > 0.3, f"centroid moved {moved} m in 5 s, shape x is {shape_x}"
    assert float(moved @ shape_x) / np.linalg.norm(moved) > 0.9, f"centroid moved {moved}, not along {shape_x}"
    stopped = float(np.linalg.norm(c3 - c2))
    assert stopped < 0.02, f"after release the centroid still moved {stopped * 100:.1f} cm in 2 s"
    after = page.evaluate("window.phalanx.frame.command")
    assert after["sent_label"] == "stop" and after["in_force"].startswith("stop")


def test_the_stick_in_its_corner_drives_the_robots_at_the_speed_limit_and_not_beyond(live, page, tmp_path):
    """The stick pushed to the box's corner (deflection (1, 1), beyond the unit disc): the robots
    move at ``limits.max_speed_m_s`` (0.15 m/s), not the 0.2 m/s the cockpit used to send, and
    "in force" shows the command within the limit."""
    limits = live["fleet"].scenario.limits
    limit = limits.max_speed_m_s
    truth = live["truth"]
    page.goto(live["url"])
    page.wait_for_function("window.phalanx.frame && window.phalanx.frame.command", timeout=15000)
    box = page.locator("#stick").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx + box["width"], cy - box["height"], steps=8)  # past the corner, up and right
    try:
        page.wait_for_function("window.phalanx.frame.command.sent_label.startsWith('drive')", timeout=30000)
        # the robots ramp to the command (max_accel_m_s2), then 3 s at full stick, on the world's clock
        t_full = truth.last_stamp() + limit / limits.max_accel_m_s2 + 0.5
        wait_for_world_time(truth, t_full + 3.0)
        recent = truth.between(t_full, t_full + 3.0)
        stamps = np.array([t for t, _ in recent])
        positions = np.stack([p for _, p in recent])  # (T, n, 2) [m]
        # the centroid's velocity: a straight-line fit over the stamps (the world's own clock)
        fit = np.polyfit(stamps - stamps[0], positions.mean(axis=1), 1)[0]
        centroid_speed = float(np.hypot(*fit))
        speeds = np.linalg.norm(np.diff(positions, axis=0), axis=2) / np.diff(stamps)[:, None]
        command = page.evaluate("window.phalanx.frame.command")
        page.screenshot(path=str(tmp_path / "joystick-corner.png"))
    finally:
        page.mouse.up()
    vx, vy = (float(v) for v in re.search(r"vx ([-+\d.]+) vy ([-+\d.]+) m/s", command["in_force"]).groups())
    assert math.hypot(vx, vy) <= limit + 1e-3, command
    assert 0.9 * limit <= centroid_speed <= 1.03 * limit, (centroid_speed, limit)
    assert float(np.median(speeds)) <= 1.1 * limit, float(np.median(speeds))  # every robot, from the world's truth


def test_without_operator_credentials_the_page_is_view_only_and_says_so(live, page, tmp_path):
    page.goto(live["watch_url"])
    page.wait_for_function(
        "window.phalanx.setup && window.phalanx.frame && window.phalanx.frame.t != null", timeout=15000
    )
    page.wait_for_timeout(500)
    page.screenshot(path=str(tmp_path / "view-only.png"))
    assert page.locator("#viewonly").is_visible()
    assert "view only" in page.locator("#viewonly").inner_text()
    assert "disabled" in page.locator("#controls").get_attribute("class")
    reply = page.evaluate(
        "fetch('api/drive', {method: 'POST', headers: {'Content-Type': 'application/json', "
        "'X-Phalanx-Client': window.phalanx.client}, "
        "body: JSON.stringify({x: 1, y: 0})}).then(r => r.json())"
    )
    assert "view only" in reply["error"]


def test_closing_the_page_while_driving_stops_the_formation(browser, live, tmp_path):
    truth = live["truth"]
    ctx = browser.new_context(viewport={"width": 1400, "height": 820}, bypass_csp=True)
    pg = ctx.new_page()
    pg.goto(live["url"])
    pg.wait_for_function("window.phalanx.frame && window.phalanx.frame.command", timeout=15000)
    box = pg.locator("#stick").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    pg.mouse.move(cx, cy)
    pg.mouse.down()
    pg.mouse.move(cx, cy - box["height"] / 2, steps=8)  # full up: +y in the shape's frame
    held_from = truth.last_stamp()  # the windows below are on the world's clock
    wait_for_world_time(truth, held_from + 2.5)
    c0 = centroid(truth)
    wait_for_world_time(truth, held_from + 3.5)
    moving = float(np.linalg.norm(centroid(truth) - c0))
    ctx.close()  # the tab goes away with the stick held
    closed = truth.last_stamp()
    wait_for_world_time(truth, closed + 3.0)
    c1 = centroid(truth)
    wait_for_world_time(truth, closed + 5.0)
    after = float(np.linalg.norm(centroid(truth) - c1))
    assert moving > 0.1, f"the formation moved only {moving * 100:.1f} cm in 1 s while the stick was held"
    assert after < 0.02, f"{after * 100:.1f} cm in 2 s after the page closed: the dead-man did not stop it"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    import subprocess

    out = tmp_path_factory.mktemp("sim") / "run.mcap"
    subprocess.run(
        [*PHALANX, "sim", "--duration", "12", "--sensor", "ideal", "--out", str(out), "--no-figures", "--no-progress"],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return out


def test_replay_of_a_sim_recording_plays_to_its_end(browser, recording, tmp_path):
    from phalanx.recording import read_recording

    proc, url = start_view([*PHALANX, "view", str(recording), "--port", str(free_port())], tmp_path / "view.log")
    ctx = browser.new_context(viewport={"width": 1400, "height": 820}, bypass_csp=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    try:
        pg.goto(url)
        pg.wait_for_function(
            "window.phalanx.frame && window.phalanx.frame.replay && window.phalanx.setup", timeout=15000
        )
        assert pg.locator("#replaybar").is_visible() and pg.locator("#drive").is_hidden()
        duration = pg.evaluate("window.phalanx.frame.replay.duration")
        pg.select_option("#speed", "5")
        pg.click("#play")
        pg.wait_for_function("window.phalanx.frame.replay.playing && window.phalanx.frame.replay.t > 2", timeout=15000)
        pg.wait_for_timeout(300)
        pg.screenshot(path=str(tmp_path / "replay-playing.png"))
        robots = pg.evaluate("window.phalanx.frame.robots")
        assert len(robots) == 4 and all(r["x"] is not None for r in robots)
        pg.select_option("#speed", "50")
        pg.wait_for_function("window.phalanx.frame.replay.ended", timeout=15000)
        pg.wait_for_timeout(300)
        pg.screenshot(path=str(tmp_path / "replay-end.png"))
        end = pg.evaluate("window.phalanx.frame.replay")
        final = pg.evaluate("window.phalanx.frame.robots")
        pg.locator("#seek").fill(str(duration / 2))  # dispatches input and change, as a drag does
        pg.wait_for_function(f"Math.abs(window.phalanx.frame.replay.t - {duration / 2}) < 0.5", timeout=15000)
    finally:
        ctx.close()
        stop_view(proc)
    assert not errors, errors
    assert end["t"] == pytest.approx(duration) and not end["playing"]
    rec = read_recording(recording)
    last = rec.truth.positions[-1]
    shown = np.array([[r["x"], r["y"]] for r in final])
    assert np.max(np.linalg.norm(shown - last, axis=1)) < 0.01
