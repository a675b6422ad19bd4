"""ViewState, Drive and the HTTP server without any process: decoded messages in, JSON out."""

from __future__ import annotations

import json
import math
import urllib.error
import urllib.request

import numpy as np
import pytest

from phalanx.core.limits import Limits
from phalanx.errors import InputError
from phalanx.operator.commands import ShapeMotion
from phalanx.scenario.examples import default_scenario_path
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import scenario_to_json
from phalanx.view.drive import Drive
from phalanx.view.live import VIEW_ONLY, LiveView
from phalanx.view.server import CLIENT_HEADER, ViewServer
from phalanx.view.state import ViewState, fit_shape
from phalanx.wire.messages import Telemetry, Truth, WorldMeta, pack_f32
from tests.factories import telemetry


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(default_scenario_path())


def meta(s) -> WorldMeta:
    return WorldMeta(fleet=s.fleet, stamp=0.0, sensor=s.sensor, scenario_json=scenario_to_json(s))


def truth(positions, stamp=1.0) -> Truth:
    p = np.asarray(positions, dtype=float)
    return Truth(
        stamp=stamp,
        positions=pack_f32(p.ravel()),
        headings=pack_f32(np.zeros(len(p))),
        velocities=pack_f32(np.zeros(p.size)),
    )


def test_fit_shape_recovers_a_rotated_translated_copy():
    rng = np.random.default_rng(3)
    shape = rng.normal(size=(6, 2))
    theta = 0.7
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    world = (shape - shape.mean(0)) @ rot.T + np.array([2.0, -1.0])
    ghost, th, c = fit_shape(world, shape)
    assert th == pytest.approx(theta)
    np.testing.assert_allclose(ghost, world, atol=1e-12)
    np.testing.assert_allclose(c, [2.0, -1.0], atol=1e-12)


def test_frame_carries_truth_edges_and_health(scenario):
    st = ViewState()
    assert st.frame(0.0)["health"]["verdict"] == "waiting"
    st.on_meta(meta(scenario), 0.0)
    pos = scenario.shape_positions() + np.array([1.0, 2.0])
    pos[1] += [0.03, 0.0]  # robot 2 3 cm to the right: edge 1-2 3 cm long
    st.on_truth(truth(pos, 4.25), 0.0)
    for r in scenario.robots:
        nb = r.neighbors
        for seq in (1, 2, 4):  # seq 3 lost
            st.on_telemetry(telemetry(r.id, nb, seq=seq, period=0.2 if seq != 4 else 0.4), 0.0)
    f = st.frame(0.5)
    assert f["t"] == 4.25
    shown = np.array([[r["x"], r["y"]] for r in f["robots"]])
    np.testing.assert_allclose(shown, pos, atol=1e-4)
    e12 = next(e for e in f["edges"] if (e["a"], e["b"]) == (1, 2))
    assert e12["err"] == pytest.approx(0.03, abs=1e-5)
    r1 = f["robots"][0]
    assert r1["gaps"] == pytest.approx(25.0) and r1["on_time"] == pytest.approx(100 * 2 / 3, abs=0.1)
    assert r1["lost"] == 0.0  # every neighbour tracked on every tick
    assert f["health"]["verdict"] == "ok"
    # silence makes it degraded, a lost neighbour too
    f = st.frame(10.0)
    assert f["health"]["verdict"] == "down" and "silent" in f["health"]["reasons"][0]


def test_muhat_is_shown_only_where_a_robot_estimates(scenario):
    st = ViewState(scenario)
    r1 = scenario.robots[0]
    flags = [True] + [False] * (len(r1.neighbors) - 1)
    st.on_telemetry(telemetry(1, r1.neighbors, muhat=[0.004] + [0.0] * (len(r1.neighbors) - 1), estimates=flags), 0.0)
    f = st.frame(0.0)
    other = r1.neighbors[0]
    edge = next(e for e in f["edges"] if {e["a"], e["b"]} == {1, other})
    ends = dict(zip((edge["a"], edge["b"]), edge["muhat"]))
    assert ends[1] == pytest.approx(0.004, abs=1e-7) and ends[other] is None


class FakeLink:
    def __init__(self):
        self.sent: list[ShapeMotion] = []

    def send(self, motion):
        self.sent.append(motion)
        return len(self.sent)

    def current(self):
        return self.sent[-1] if self.sent else None


def test_drive_scales_quantises_and_stops_on_release_and_silence():
    now = [0.0]
    link = FakeLink()
    lim = Limits(max_speed_m_s=0.2, max_rotation_deg_s=20.0)
    d = Drive(link, lim, deadman_s=0.5, clock=lambda: now[0])
    d.stick(1.0, 0.0)
    assert (link.sent[-1].vx, link.sent[-1].vy, link.sent[-1].omega) == (0.2, 0.0, 0.0)
    d.stick(1.0, 0.001)  # below one quantum: no new command
    assert len(link.sent) == 1
    d.stick(3.0, 4.0, -1.0)  # clamped to the unit disc, then to the limits
    m = link.sent[-1]
    assert math.hypot(m.vx, m.vy) <= 0.2 + 1e-12 and (m.vx, m.vy) == pytest.approx((0.12, 0.16), abs=0.005)
    assert m.omega == -math.radians(20)
    d.release()
    assert link.sent[-1].label == "stop" and link.sent[-1].vx == 0.0
    d.stick(0.0, -0.5)
    now[0] = 0.4
    assert not d.tick()
    now[0] = 1.0
    assert d.tick() and link.sent[-1].label == "stop"
    assert not d.tick()
    with pytest.raises(InputError, match="finite"):
        d.stick(float("nan"), 0.0)


@pytest.mark.parametrize("lim", [Limits(), Limits(max_speed_m_s=0.153, max_rotation_deg_s=7.3)])
def test_the_sticks_full_deflection_is_the_limit_exactly_and_never_beyond(lim):
    """Full stick on an axis is max_speed_m_s / max_rotation_deg_s exactly (whatever rounding the
    quantiser does), and no deflection, corners included, goes beyond them."""
    link = FakeLink()
    d = Drive(link, lim)
    d.stick(1.0, 0.0, -1.0)
    assert (link.sent[-1].vx, link.sent[-1].omega) == (lim.max_speed_m_s, -lim.max_omega_rad_s)
    d.stick(0.0, -1.0, 1.0)
    assert (link.sent[-1].vy, link.sent[-1].omega) == (-lim.max_speed_m_s, lim.max_omega_rad_s)
    for x, y in [(1, 1), (-1, 1), (0.7072, 0.7072), (5, -5), (0.99, 0.2), (0.3, 0.97)]:
        d.stick(x, y, 1.0)
        m = link.sent[-1]
        assert math.hypot(m.vx, m.vy) <= lim.max_speed_m_s and abs(m.omega) <= lim.max_omega_rad_s
        assert lim.excesses(m) == []
    d.stick(1.0, 1.0)
    assert math.hypot(link.sent[-1].vx, link.sent[-1].vy) == pytest.approx(lim.max_speed_m_s)


def test_drive_scale_buttons_ramp_within_the_scale_rate_and_range():
    """The buttons step the scale by 1.1 over 2 s, or longer where max_scale_rate needs it (here
    0.1 over 4 s, 0.025/s, not 0.05/s), and stop at max_scale / min_scale."""
    link = FakeLink()
    lim = Limits()
    d = Drive(link, lim, scale_step=1.1, scale_over_s=2.0)
    d.scale(1)
    m = link.sent[-1]
    assert (m.scale, m.scale_target) == (1.0, pytest.approx(1.1)) and m.scale_rate == pytest.approx(lim.max_scale_rate)
    assert lim.excesses(m, from_scale=1.0) == []
    for _ in range(10):
        d.scale(1)
    assert link.sent[-1].scale_target == lim.max_scale and abs(link.sent[-1].scale_rate) <= lim.max_scale_rate
    for _ in range(20):
        d.scale(-1)
    assert link.sent[-1].scale_target == lim.min_scale and abs(link.sent[-1].scale_rate) <= lim.max_scale_rate
    with pytest.raises(InputError, match="direction"):
        d.scale(2)


def test_a_view_without_operator_credentials_refuses_to_drive(scenario):
    live = LiveView(None)
    live.receive(meta(scenario), 0.0)
    assert live.setup()["operator"] is False and live.setup()["operator_note"] == VIEW_ONLY
    with pytest.raises(InputError, match="view only"):
        live.post("drive", {"x": 1, "y": 0}, "page")


def _get(url, timeout=5.0):
    return urllib.request.urlopen(url, timeout=timeout)


def test_server_serves_the_page_streams_frames_and_guards_posts(scenario):
    live = LiveView(None)
    live.receive(meta(scenario), 0.0)
    live.receive(truth(scenario.shape_positions()), 0.0)
    with ViewServer(live, "127.0.0.1", 0, rate_hz=20) as srv:
        base = f"http://127.0.0.1:{srv.port}"
        page = _get(base + "/").read().decode()
        assert "static/app.js" in page and "http" not in page.split("<body>")[1].split("static/app.js")[0].replace(
            "title", ""
        )
        assert b"EventSource" in _get(base + "/static/app.js").read()
        with _get(base + "/events") as ev:
            got, events = b"", []
            while len(events) < 3:
                got += ev.read1(65536)
                events = [e for e in got.split(b"\n\n") if e.startswith(b"event: frame")]
        setup = json.loads(got.split(b"event: setup\ndata: ")[1].split(b"\n\n")[0])
        assert setup["robots"] == [1, 2, 3, 4]
        frame = json.loads(events[0].split(b"data: ", 1)[1])
        assert len(frame["robots"]) == 4 and frame["robots"][0]["x"] == pytest.approx(-0.5, abs=1e-4)
        req = urllib.request.Request(base + "/api/drive", data=b'{"x": 1}', headers={"Content-Type": "text/plain"})
        with pytest.raises(urllib.error.HTTPError) as err:
            _get(req)
        assert err.value.code == 403
        req = urllib.request.Request(
            base + "/api/drive", data=b'{"x": 1}', headers={"Content-Type": "application/json"}
        )
        with pytest.raises(urllib.error.HTTPError) as err:
            _get(req)
        assert err.value.code == 403  # names no open stream of this server
        with _get(base + "/events") as ev:  # the page's own stream, open while it posts
            hello = b""
            while b"\n\n" not in hello:
                hello += ev.read1(65536)
            client = json.loads(hello.split(b"data: ")[1].split(b"\n\n")[0])["client"]
            req = urllib.request.Request(
                base + "/api/drive",
                data=b'{"x": 1}',
                headers={"Content-Type": "application/json", CLIENT_HEADER: client},
            )
            with pytest.raises(urllib.error.HTTPError) as err:
                _get(req)
            assert err.value.code == 400 and "view only" in err.value.read().decode()
        with pytest.raises(urllib.error.HTTPError) as err:
            _get(base + "/static/../state.py")
        assert err.value.code == 404


def test_server_beyond_loopback_needs_a_token(scenario):
    live = LiveView(None)
    with pytest.raises(InputError, match="token"):
        ViewServer(live, "0.0.0.0", 0)
    with ViewServer(live, "127.0.0.1", 0, token="s3cret") as srv:
        base = f"http://127.0.0.1:{srv.port}"
        with pytest.raises(urllib.error.HTTPError) as err:
            _get(base + "/")
        assert err.value.code == 403
        assert _get(base + "/?token=s3cret").status == 200
        assert srv.url.endswith("/?token=s3cret")


def test_a_fleet_whose_ticks_send_friction_pulses_shows_no_telemetry_lost(tmp_path):
    """The shipped square on the deadzone base, with its friction compensator: ticks send pulse starts and stops
    between them, which take command seqs; the cockpit counts ticks, so a run that lost no
    telemetry shows 0 % lost, and one that lost every third message shows a third."""
    from phalanx.sim.lockstep import run_lockstep  # the whole simulator: only this test needs it

    scn = load_scenario(default_scenario_path(), ["world.base='deadzone'"])  # the compensator's pulses
    rec = run_lockstep(scn, 20.0, tmp_path / "run.mcap").recorded
    assert rec is not None
    ticks = {rid: len(tel) for rid, tel in rec.telemetry.items()}
    cmds = {rid: len(c) for rid, c in rec.commands.items()}
    assert all(cmds[rid] > ticks[rid] for rid in ticks), "the run sent no pulses: nothing is tested"
    for drop_every, want in ((0, 0.0), (3, 100 / 3)):
        st = ViewState()
        st.on_meta(meta(scn), 0.0)
        st.on_truth(truth(scn.shape_positions()), 0.0)
        for messages in _telemetry_messages(tmp_path / "run.mcap").values():
            for k, msg in enumerate(messages):
                if not (drop_every and k % drop_every == 1):
                    st.on_telemetry(msg, 0.0)
        for row in st.frame(0.0)["robots"]:
            assert row["gaps"] == pytest.approx(want, abs=2.5), (drop_every, row)


def _telemetry_messages(path) -> dict[int, list[Telemetry]]:
    from mcap.reader import make_reader

    from phalanx.recording import codec

    out: dict[int, list[Telemetry]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if "/telemetry/" in channel.topic:
                msg = codec.decode_json(message.data, Telemetry)
                out.setdefault(msg.robot, []).append(msg)
    return out
