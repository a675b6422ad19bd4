"""The ACL's rules for agents on the ROS 2 port, as data (the live checks are in
test_ros2_fleet.py): agent K keeps op/K and telemetry/K, trades scan/K and cmd/K for its
robot's ROS 2 scan and cmd_vel, and a site router and the rate limits carry the same."""

from __future__ import annotations

from phalanx.runtime import session
from phalanx.runtime.ros2_robots import ros2_keys
from phalanx.scenario.load import load_scenario
from phalanx.wire import keys


def _keys(rules, flow, message):
    return {k for r in rules if flow in r["flows"] and message in r["messages"] for k in r["key_exprs"]}


def test_an_agent_on_the_ros2_port_is_given_its_robots_ros2_keys_instead_of_scan_and_cmd():
    scn = load_scenario(None, ["port.kind=ros2"])
    ros2, f = ros2_keys(scn), scn.fleet
    plain = session.user_rules(f, "agent-2")
    rules = session.user_rules(f, "agent-2", ros2)
    assert _keys(plain, "ingress", "declare_subscriber") == {keys.scan(f, 2), keys.op(f, 2)}
    assert _keys(rules, "ingress", "declare_subscriber") == {ros2[2].scan, keys.op(f, 2)}
    assert _keys(rules, "ingress", "put") == {ros2[2].cmd_vel, keys.telemetry(f, 2)}
    assert _keys(rules, "ingress", "liveliness_token") == {ros2[2].agent_tokens, keys.alive(f, "agent-2")}
    world = session.user_rules(f, "world", ros2)
    assert {ros2[k].cmd_vel for k in ros2} <= _keys(world, "ingress", "declare_subscriber")
    assert {ros2[k].scan for k in ros2} | {ros2[1].tf} <= _keys(world, "ingress", "put")


def test_a_site_router_and_the_rate_limits_carry_the_ros2_keys():
    scn = load_scenario(None, ["port.kind=ros2"])
    ros2, f = ros2_keys(scn), scn.fleet
    edge = session.site_acl_rules(f, [1, 2], ["eth0"], ros2=ros2)
    uplink = [r for r in edge["rules"] if r["id"].startswith("uplink-")]
    assert ros2[1].cmd_vel in _keys(uplink, "egress", "put") and keys.cmd(f, 1) not in _keys(uplink, "egress", "put")
    limited = {r["key_expr"] for r in session.rate_limits(f, [1, 2, 3, 4], ros2=ros2)[0]["rules"]}
    assert {ros2[3].scan, ros2[3].cmd_vel, ros2[3].odom, ros2[3].tf} <= limited
