"""The paper's square over three "hosts", each with its own router, and one link cut.

Three network namespaces joined by veth pairs (made and removed by the test):

    hub      10.77.1.1 ── 10.77.1.2   robots-a    site router, agents 1, 2, 3
    (hub router, world,
     recorder, keeper)
             10.77.2.1 ── 10.77.2.2   robots-b    site router, agent 4

Every process is a client of the router on its own host's loopback; the site routers connect to
the hub over their veth as ``router-robots-a`` / ``router-robots-b``, and both ends' ACLs let
through only the flows of the agents behind that site. Timeline (wall time after start; the
recording on the hub is read while it is written to see when a step's condition holds):

    0 s    all processes start; the square settles and the estimators converge
    T      `phalanx operator translate 0.02 0` (on the hub) once the recording shows the square
           held and every mu-hat converged over the last seconds (what the tests check), at
           most 90 s (about 20 s on an idle machine)
    T+6 s  robots-b's link goes down (``ip link set ... down``) for 5 s (later if the
           translate verb took long: at least 3 s after it returned)
    +5 s   the link is back; robot 4 rejoins
    +2 s   `phalanx operator stop`
    +90 s  at most: stop once the recording shows robot 4 back and the square holding (a few
           seconds on an idle machine; a loaded one reconnects and settles later)

The recording (written on the hub) must show what one host shows: the square settled and mu-hat
converged; during the cut only robot 4 stops (the world's motor watchdog) while robots 1-3
keep their loops closed and go on translating; after it robot 4 is back and the square holds.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from phalanx.analysis.report import shape_errors
from phalanx.runtime import session as runtime_session
from tests.runtime import netns
from tests.runtime.helpers import estimates_against_truth, wait_for_recording

pytestmark = pytest.mark.multiprocess

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "examples" / "paper_static_calibrated.toml"
SITES = {"robots-a": [1, 2, 3], "robots-b": [4]}
HUB_ADDR = {"robots-a": "10.77.1.1", "robots-b": "10.77.2.1"}
SITE_ADDR = {"robots-a": "10.77.1.2", "robots-b": "10.77.2.2"}
ENDPOINT = "tcp/127.0.0.1:7447"  # every host's own loopback
CUT_AFTER_S, CUT_S, STOP_AFTER_S = 6.0, 5.0, 2.0
HOLD_WAIT_S = REJOIN_WAIT_S = 90.0
"""Bounds on the waits for a condition (the square held, robot 4 back): each wait ends as soon as
the recording shows it, so the bound only matters on a machine too loaded to get there sooner."""
WAIT_MARGIN = 0.7
"""The wait for the square to hold asks for this fraction of each bound the tests then check."""
MOVING_S = 3.0  # the cut comes at least this long after the translate verb returned
V = 0.02  # [m/s] slow: the square still drags robot 4's neighbours only a few cm during the cut
START_TIMEOUT_S = 20.0


@dataclass
class Run:
    recording: object
    scenario: object
    t_translate: float  # wall time.time() of each step
    t_sent: float  # when the translate verb returned (it listens for the command in force first)
    t_cut: float
    t_up: float
    logs: dict[str, str]


def phalanx(*args: str) -> list[str]:
    return [sys.executable, "-m", "phalanx", *args]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Run:
    reason = netns.unavailable()
    if reason:
        pytest.skip(f"several hosts need network namespaces: {reason}")
    from phalanx.recording import read_recording
    from phalanx.runtime.plan import write_agent_configs
    from phalanx.scenario.load import load_scenario

    tmp = tmp_path_factory.mktemp("multihost")
    scn = load_scenario(SCENARIO, [])
    run_dir = runtime_session.create_run_dir(
        scn.fleet, [r.id for r in scn.robots], ENDPOINT, path=tmp / "run", sites=SITES
    )
    creds = lambda user: str(run_dir.credentials_file(user))  # noqa: E731
    configs = write_agent_configs(scn, run_dir.path)  # each agent knows only itself
    record = tmp / "run.mcap"
    logs = tmp / "logs"
    logs.mkdir()
    procs = {}
    with netns.Hosts("phx") as hosts:
        hosts.add("hub")
        for site in SITES:
            hosts.add(site)
            hosts.link("hub", site, HUB_ADDR[site], SITE_ADDR[site])

        def start(host: str, name: str, argv: list[str], ready: str | None = None):
            procs[name] = p = hosts.spawn(host, argv, logs / f"{name}.log")
            if ready and not p.wait_for_log(ready, START_TIMEOUT_S):
                pytest.fail(f"{name} did not start:\n{p.log_text()}")
            return p

        listen = [x for e in SITES for x in ("--listen", f"tcp/{HUB_ADDR[e]}:7447")]
        start(
            "hub",
            "router-hub",
            phalanx("router", "--run-dir", str(run_dir.path), "--listen", ENDPOINT, *listen),
            "router listening on",
        )
        for site in SITES:
            start(
                site,
                f"router-{site}",
                phalanx(
                    "router",
                    "--run-dir",
                    str(run_dir.path),
                    "--site",
                    site,
                    "--connect",
                    f"tcp/{HUB_ADDR[site]}:7447",
                    "--uplink-interface",
                    hosts.iface(site, "hub"),
                    "--listen",
                    ENDPOINT,
                ),
                "router listening on",
            )
        start(
            "hub", "recorder", phalanx("record", "--out", str(record), "--credentials", creds("recorder"), "--no-scans")
        )
        start("hub", "world", phalanx("world", str(SCENARIO), "--credentials", creds("world")))
        start(
            "hub",
            "operator",
            phalanx(
                "operator",
                "--scenario",
                str(SCENARIO),
                "--credentials",
                creds("keeper"),
                "serve",
                "--no-play-scenario",
            ),
        )
        for site, robots in SITES.items():
            for r in robots:
                start(
                    site,
                    f"agent-{r}",
                    phalanx("agent", "--config", str(configs[r]), "--credentials", creds(f"agent-{r}")),
                )
        t0 = time.monotonic()
        at = lambda t: time.sleep(max(0.0, t0 + t - time.monotonic()))  # noqa: E731
        operator = phalanx("operator", "--scenario", str(SCENARIO), "--credentials", creds("operator"))
        wait_for_recording(record, lambda rec: not holding_problems(rec, scn, time.time(), WAIT_MARGIN), HOLD_WAIT_S)
        translate_at = time.monotonic() - t0
        t_translate = time.time()
        hosts.run("hub", [*operator, "translate", str(V), "0"])  # waits for every robot to confirm
        t_sent = time.time()
        cut_at = max(translate_at + CUT_AFTER_S, time.monotonic() - t0 + MOVING_S)
        at(cut_at)
        t_cut = time.time()
        hosts.set_link("robots-b", "hub", up=False)
        at(cut_at + CUT_S)
        t_up = time.time()
        hosts.set_link("robots-b", "hub", up=True)
        at(cut_at + CUT_S + STOP_AFTER_S)
        hosts.run("hub", [*operator, "stop"])
        wait_for_recording(record, lambda rec: not rejoin_problems(rec, scn), REJOIN_WAIT_S)
        died = {n: p.popen.returncode for n, p in procs.items() if p.popen.poll() is not None}
        for name in [n for n in procs if n.startswith("agent-")] + ["operator", "world", "recorder"]:
            procs[name].stop()
        # routers stop with the namespaces (Hosts.close)
    texts = {n: p.log_text() for n, p in procs.items()}
    assert not died, f"processes died during the run: {died}\n" + "\n".join(f"== {n}\n{texts[n][-2000:]}" for n in died)
    return Run(read_recording(record), scn, t_translate, t_sent, t_cut, t_up, texts)


def window(times_ns: np.ndarray, t_from: float, t_to: float) -> np.ndarray:
    t = times_ns / 1e9
    return np.flatnonzero((t >= t_from) & (t <= t_to))


def holding_problems(rec, scn, t: float, margin: float = 1.0) -> list[str]:
    """Why the square is not yet seen holding with every mu-hat converged just before wall time
    ``t`` (the first two checks of the tests below, on the 8 s and 3 s before ``t``), each bound
    times ``margin`` (the wait asks for a margin: the recording it reads lags by up to a second)."""
    problems = []
    idx = window(rec.truth.log_time_ns, t - 8.0, t)
    if len(idx) <= 100:
        return [f"{len(idx)} truth samples in the last 8 s"]
    err = np.abs(shape_errors(rec)[idx])
    if not err.max() < 0.02 * margin:
        problems.append(f"edge errors up to {err.max() * 1e3:.1f} mm while holding")
    for me, other, mu_hat, mu_true in estimates_against_truth(rec, scn, t - 3.0, t):
        if not abs(mu_hat - mu_true) < 0.003 * margin:
            problems.append(f"robot {me} edge {me}-{other}: mu_hat {mu_hat * 1e3:.1f} mm, true {mu_true * 1e3:.1f} mm")
    return problems


def telemetry_shortfall(rec, t_from: float, t_to: float) -> str | None:
    """Why robot 4's telemetry in the wall-time window is short of what robots 1-3 (on the same
    machine, so as loaded) sent in it: fewer than 80 % of the least of theirs, or None."""
    counts = {r: len(window(rec.telemetry[r].log_time_ns, t_from, t_to)) for r in (1, 2, 3, 4)}
    if counts[4] > 0.8 * min(counts[r] for r in (1, 2, 3)) and counts[4] > 0:
        return None
    return f"robot 4: {counts[4]} telemetry samples in {t_to - t_from:.0f} s, robots 1-3 {counts[1]}/{counts[2]}/{counts[3]}"


def rejoin_problems(rec, scn) -> list[str]:
    """Why robot 4 is not yet seen back with the square holding at the end of the recording
    (the last test below: robot 4's telemetry over the last 8 s, the edge errors over the last 5 s)."""
    problems = []
    end = rec.truth.log_time_ns[-1] / 1e9
    short = telemetry_shortfall(rec, end - 8.0, end)
    if short:
        problems.append(short)
    idx = window(rec.truth.log_time_ns, end - 5.0, end)
    err = np.abs(shape_errors(rec)[idx])
    if not err.max() < 0.02:
        problems.append(f"edge errors up to {err.max() * 1e3:.1f} mm after the rejoin")
    return problems


def test_routers_link_and_see_every_agent_behind_the_sites(run):
    hub = run.logs["router-hub"]
    for site, robots in SITES.items():
        assert f"site={site} hub=tcp/{HUB_ADDR[site]}:7447" in run.logs[f"router-{site}"]
        for r in robots:
            assert f"router login user=agent-{r} " in hub, hub  # its token crossed the site router
            assert f"router login user=agent-{r} " in run.logs[f"router-{site}"]
    assert "duplicate login" not in hub


def test_square_settles_and_mu_hat_converges_as_on_one_host(run):
    rec, scn = run.recording, run.scenario
    idx = window(rec.truth.log_time_ns, run.t_translate - 8.0, run.t_translate)
    assert len(idx) > 100
    err = np.abs(shape_errors(rec)[idx])
    print(f"worst edge error while holding: {err.max() * 1e3:.1f} mm")
    assert err.max() < 0.02, f"edge errors up to {err.max() * 1e3:.1f} mm while holding"
    estimates = estimates_against_truth(rec, scn, run.t_translate - 3.0, run.t_translate)
    for me, other, mu_hat, mu_true in estimates:
        print(f"robot {me} edge {me}-{other}: mu_hat {mu_hat * 1e3:.2f} mm, true {mu_true * 1e3:.2f} mm")
        assert abs(mu_hat - mu_true) < 0.003, (
            f"robot {me} edge {me}-{other}: mu_hat {mu_hat * 1e3:.1f} mm, true {mu_true * 1e3:.1f} mm"
        )
    assert len(estimates) == len(scn.edges)


def test_a_cut_link_stops_only_the_robot_behind_it(run):
    rec = run.recording
    cut_from, cut_to = run.t_cut + 1.0, run.t_up  # the watchdog (0.6 s) has fired by cut_from
    before = (run.t_cut - 10.0, run.t_cut)
    for r in (1, 2, 3, 4):
        tel = rec.telemetry[r]
        n_before = len(window(tel.log_time_ns, *before)) / (before[1] - before[0])
        n_cut = len(window(tel.log_time_ns, cut_from, cut_to)) / (cut_to - cut_from)
        if r == 4:
            assert n_cut == 0, f"robot 4's telemetry reached the hub during the cut ({n_cut:.1f}/s)"
        else:
            assert n_cut > 0.8 * n_before, f"robot {r}: {n_cut:.1f} telemetry/s during the cut, {n_before:.1f}/s before"
        cmds = rec.commands[r]
        c_cut = len(window(cmds.log_time_ns, cut_from, cut_to)) / (cut_to - cut_from)
        if r == 4:
            assert c_cut == 0, f"commands of robot 4 reached the world during the cut ({c_cut:.1f}/s)"
        else:  # every tick sends a command (a friction-compensation pulse adds its start and stop)
            assert c_cut > 0.8 * n_cut, f"robot {r}: {c_cut:.1f} commands/s during the cut for {n_cut:.1f} ticks/s"
    # the world got no command for robot 4 and its watchdog stopped it; the others went on
    idx = window(rec.truth.log_time_ns, cut_from, cut_to)
    assert len(idx) > 0
    v = rec.truth.speeds[idx]
    assert v[:, 3].max() == 0.0, f"robot 4 moved at up to {v[:, 3].max() * 1e3:.2f} mm/s with its link cut"
    moving = window(rec.truth.log_time_ns, run.t_sent + 1.0, run.t_cut)
    assert len(moving) > 0 and rec.truth.speeds[moving, 3].mean() > 0.25 * V, "robot 4 did not move before the cut"
    print("mean speeds during the cut [mm/s]:", np.round(v.mean(axis=0) * 1e3, 1))
    # robots 1-3 go on moving (slower than V: the shape's edges to the stopped robot 4 hold them back)
    for k in (0, 1, 2):
        travelled = v[:, k].mean() * (cut_to - cut_from)
        assert travelled > 0.01, f"robot {k + 1} stopped too (moved {travelled * 1e3:.1f} mm during the cut)"


def test_the_robot_rejoins_after_the_link_is_back(run):
    rec = run.recording
    tel = rec.telemetry[4]
    after = window(tel.log_time_ns, run.t_up, run.t_up + 60.0)
    assert len(after) > 0, "robot 4 never came back"
    back = tel.log_time_ns[after[0]] / 1e9 - run.t_up
    print(f"robot 4 telemetry back {back:.2f} s after the link came up")
    end = rec.truth.log_time_ns[-1] / 1e9
    # as many ticks as its neighbours in the last 8 s (a loaded machine slows them all alike)
    assert telemetry_shortfall(rec, end - 8.0, end) is None, telemetry_shortfall(rec, end - 8.0, end)
    idx = window(rec.truth.log_time_ns, end - 5.0, end)
    err = np.abs(shape_errors(rec)[idx])
    print(f"worst edge error in the last 5 s: {err.max() * 1e3:.1f} mm")
    assert err.max() < 0.02, f"edge errors up to {err.max() * 1e3:.1f} mm after the rejoin"
