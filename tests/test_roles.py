"""The role table (phalanx/roles.py) against everything derived from it: the router's ACL, every
loop's and shell's subscriptions, the recorder's key set, the fleet plan, up's supervisor and the
compose rendering. Each test fails when one of them disagrees with the table."""

from __future__ import annotations

import dataclasses
import importlib
from pathlib import Path
from unittest import mock

import pytest

from phalanx import roles
from phalanx.build import build_keeper, build_lockstep
from phalanx.clock import SimClock, SimTimebase
from phalanx.errors import InputError
from phalanx.operator.confirm import FleetWatch
from phalanx.runtime import launcher, session
from phalanx.runtime import plan as fleet_plan
from phalanx.runtime.recorder import Recorder
from phalanx.runtime.supervisor import DEFAULT_POLICIES, Supervisor
from phalanx.runtime.view import view_key_exprs
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.sim.lockstep import run_lockstep
from phalanx.wire import keys

SCENARIO = Path(__file__).resolve().parents[1] / "examples" / "paper_static_calibrated.toml"
ROBOTS = [1, 2, 3, 4, 5]


class Spy:
    """A transport that passes everything to ``inner`` and keeps what was subscribed."""

    def __init__(self, inner):
        self.inner = inner
        self.subscribed: list[str] = []

    def publish(self, key, payload):
        self.inner.publish(key, payload)

    def subscribe(self, key_expr, handler):
        self.subscribed.append(key_expr)
        return self.inner.subscribe(key_expr, handler)


def allowed_flows(acl: dict, user: str) -> set[tuple[str, str, str]]:
    rules = {r["id"]: r for r in acl["rules"]}
    (policy,) = [p for p in acl["policies"] if p["id"] == user]
    return {
        (flow, message, key)
        for rule_id in policy["rules"]
        for flow in rules[rule_id]["flows"]
        for message in rules[rule_id]["messages"]
        for key in rules[rule_id]["key_exprs"]
    }


def expected_flows(fleet: str, user: str) -> set[tuple[str, str, str]]:
    """What the table says ``user`` may do, expanded by hand from the declared reads and writes."""
    robot = int(user.split("-")[1]) if user.startswith("agent-") else None
    out = {("ingress", "liveliness_token", keys.alive(fleet, user))}
    for role in roles.roles_of_user(user):
        for use in role.reads:
            key = keys.of_kind(fleet, use.kind, robot if use.whose == "own" else ("*" if use.whose else None))
            out |= {("ingress", "declare_subscriber", key), ("egress", "put", key)}
        for use in role.writes:
            key = keys.of_kind(fleet, use.kind, robot if use.whose == "own" else ("*" if use.whose else None))
            kind_level = keys.of_kind(fleet, use.kind, "*" if use.whose else None)
            out |= {("ingress", "put", key), ("egress", "declare_subscriber", kind_level)}
        if role.watches_sessions:
            every = keys.alive(fleet, "*", "*")
            out |= {("ingress", m, every) for m in ("declare_liveliness_subscriber", "liveliness_query")}
            out |= {("egress", m, every) for m in ("liveliness_token", "reply")}
    return out


def test_every_config_type_the_table_names_exists():
    for role in roles.ROLES.values():
        module, _, name = role.config.rpartition(".")
        assert isinstance(getattr(importlib.import_module(module), name), type), role.config


def test_the_routers_acl_for_a_fleet_is_what_the_table_says():
    acl = session.acl_rules("paper", ROBOTS)
    users = [p["id"] for p in acl["policies"]]
    assert users == session.users(ROBOTS) == [*roles.FIXED_USERS, *(f"agent-{r}" for r in ROBOTS)]
    for user in users:
        assert allowed_flows(acl, user) == expected_flows("paper", user), user
    # the table's one promise that matters most, checked without the table: an agent touches
    # only its own robot's keys (and learns only at the kind level that others subscribe)
    for flow, message, key in allowed_flows(acl, "agent-3"):
        assert key.endswith("/3") or (flow, message) == ("egress", "declare_subscriber") or "/alive/agent-3/" in key


def test_a_change_to_the_table_changes_the_acl(monkeypatch):
    """The ACL is derived, not a copy: give agents every robot's scans and the router allows it."""
    greedy = dataclasses.replace(roles.AGENT, reads=(roles.every("scan"), roles.own("op")))
    monkeypatch.setitem(roles.ROLES, "agent", greedy)
    monkeypatch.setattr(roles, "AGENT", greedy)
    assert ("ingress", "declare_subscriber", keys.scan("paper", "*")) in allowed_flows(
        session.acl_rules("paper", ROBOTS), "agent-2"
    )


def test_every_loop_of_a_run_subscribes_exactly_what_its_role_reads():
    scenario = load_scenario(SCENARIO)
    f = scenario.fleet
    bus = InMemoryBus()
    spies: dict[tuple[str, int | None], Spy] = {}

    def transport_for(role: str, robot: int | None) -> Spy:
        return spies.setdefault((role, robot), Spy(bus))

    build_lockstep(scenario, SimTimebase(), transport_for)
    assert sorted(spies) == sorted(
        [("world", None), ("keeper", None), ("player", None), *(("agent", r.id) for r in scenario.robots)]
    )
    for (name, robot), spy in spies.items():
        assert spy.subscribed == roles.role(name).read_exprs(f, robot), name


def test_the_operators_verbs_subscribe_what_the_operator_role_reads():
    scenario = load_scenario(SCENARIO)
    spy = Spy(InMemoryBus())
    build_keeper(scenario, spy, SimClock(SimTimebase()), period_s=None)
    FleetWatch(spy, scenario.fleet)
    assert sorted(spy.subscribed) == sorted(roles.OPERATOR.read_exprs(scenario.fleet))


def test_the_view_and_ups_status_read_what_their_users_may():
    assert [k for _, k in view_key_exprs("paper", scans=True)] == roles.VIEW.read_exprs("paper")
    assert keys.scan("paper", "*") not in [k for _, k in view_key_exprs("paper", scans=False)]
    session_ = mock.MagicMock()
    fleet = mock.MagicMock()
    fleet.scenario.fleet = "paper"
    with mock.patch.object(launcher, "open_client", return_value=session_) as opened:
        launcher._monitor(fleet, mock.MagicMock())
    fleet.creds.assert_called_once_with(session.STATUS)  # its own user, not the recorder's (bound to one session)
    assert opened.call_args.args[0] == fleet.creds.return_value
    subscribed = [c.args[0] for c in session_.declare_subscriber.call_args_list]
    assert subscribed == [u.expr("paper") for u in roles.STATUS.reads if u.kind in launcher.STATUS_KINDS]
    assert sorted(subscribed) == sorted([keys.telemetry("paper", "*"), keys.truth("paper"), keys.op("paper", "*")])


def test_both_recorders_subscribe_every_kind_the_recorder_role_reads(tmp_path):
    fake = mock.MagicMock()
    fake.declare_subscriber.return_value.try_recv.return_value = None
    rec = Recorder(fake, "paper", tmp_path / "run.mcap", writer_factory=lambda path, fleet: mock.MagicMock())
    rec.start()
    rec.stop()
    assert [c.args[0] for c in fake.declare_subscriber.call_args_list] == roles.RECORDER.read_exprs("paper")
    assert len(set(roles.RECORDER.read_exprs("paper"))) == len(keys.PER_ROBOT) + len(keys.FLEET_KINDS)

    scenario = load_scenario(SCENARIO, ["duration_s=0.5"])
    bus = InMemoryBus()
    spy = Spy(bus)
    run_lockstep(
        scenario,
        out=tmp_path / "sim.mcap",
        include_scans=True,
        transport_for=lambda r, k: spy if r == "recorder" else bus,
    )
    assert spy.subscribed == roles.RECORDER.read_exprs(scenario.fleet)


@pytest.mark.parametrize("target", ["local", "compose"])
def test_the_plan_and_its_renderings_restart_what_the_table_restarts(target, tmp_path):
    scenario = load_scenario(SCENARIO)
    plan = fleet_plan.build_plan(scenario, str(SCENARIO), target=target, run_dir=str(tmp_path))
    for p in plan.processes:
        policy = roles.process_policy(p.role)
        assert p.restart == ("on-failure" if policy.restart else "no"), p.name
        hosted = [r for r in roles.ROLES.values() if r.process == p.role]
        assert hosted, f"plan process {p.name} hosts no role of the table"
        if p.role == "agent":
            assert p.user == roles.AGENT.user_name(int(p.name.split("-")[1]))
        elif p.role != "router":
            assert p.user in {r.user for r in hosted}
    assert {p.role for p in plan.processes} == {r.process for r in roles.ROLES.values() if r.process} - {"view"}
    if target == "compose":
        doc = fleet_plan.compose_document(plan)
        assert {n: s["restart"] for n, s in doc["services"].items()} == {p.name: p.restart for p in plan.processes}
    never = fleet_plan.build_plan(scenario, str(SCENARIO), target=target, run_dir=str(tmp_path), restart=False)
    assert {p.restart for p in never.processes} == {"no"}


def test_ups_supervisor_restarts_with_the_tables_policies():
    assert DEFAULT_POLICIES == {r.process: r.restart for r in roles.ROLES.values() if r.process and r.restart.restart}
    sup = Supervisor(fleet=None)
    for name, role in [("world", roles.WORLD), ("agent-3", roles.AGENT), ("operator", roles.KEEPER)]:
        assert sup.policy(name) == role.restart
    assert not sup.policy("view").restart  # the cockpit is not restarted
    assert not Supervisor(fleet=None, enabled=False).policy("world").restart


def test_roles_that_share_a_process_share_its_restart_policy():
    by_process: dict[str, set] = {}
    for r in roles.ROLES.values():
        if r.process:
            by_process.setdefault(r.process, set()).add(r.restart)
    assert all(len(policies) == 1 for policies in by_process.values()), by_process


def test_up_resolves_the_scenario_once_and_its_children_read_it_as_it_is(tmp_path, monkeypatch):
    import phalanx.scenario.load as scenario_load
    from phalanx.runtime.launcher import Fleet, resolve_fleet
    from tests.runtime.helpers import free_port

    resolved: list[str] = []
    real = scenario_load.resolve
    monkeypatch.setattr(scenario_load, "resolve", lambda scn, source="": resolved.append(source) or real(scn, source))

    overrides, scenario = resolve_fleet(SCENARIO, ["seed=3"], None)
    fleet = Fleet(SCENARIO, overrides, port=free_port(), run_dir=tmp_path / "run", scenario=scenario)
    assert resolved == [str(SCENARIO)]  # once, for the launcher, the plan, the agents' configs
    for name in ("world", "operator"):
        argv = fleet.plan.process(name).argv
        assert str(fleet.resolved) in argv and "--set" not in argv, argv
    assert load_scenario(fleet.resolved) == scenario  # what they read: the same scenario, not resolved again
    assert resolved == [str(SCENARIO)]
    with pytest.raises(InputError, match="takes no overrides"):
        load_scenario(fleet.resolved, ["seed=4"])
