"""Limits, sequence numbers, the fleet's shape and confirmations, without a router.

Every finding of issue 7 that does not need processes: absurd values refused or clamped in one
line, script steps beyond the limits refused by ``validate``, seq wrap, the operator's model
learned from ``world/shape`` (and never any truth), teleop's quit, and why a robot did not
confirm.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest
from typer.testing import CliRunner

from phalanx.agents.controller import Controller, OperatorOutcome
from phalanx.agents.inputs import operator_input
from phalanx.agents.tracker import Observation
from phalanx.cli import app
from phalanx.core.limits import Limits
from phalanx.errors import InputError, ScenarioError
from phalanx.operator.commands import LimitError, OperatorModel, ShapeMotion, within_limits
from phalanx.operator.confirm import FleetWatch
from phalanx.operator.teleop import Teleop
from phalanx.scenario.limits import LimitsSpec
from phalanx.scenario.load import load_scenario
from phalanx.sim.bus import InMemoryBus
from phalanx.wire import keys
from phalanx.wire.codec import decoder_for_kind, encode
from phalanx.wire.messages import SEQ_MODULUS, OperatorCommand, pack_f32, seq_after, seq_newer
from phalanx.world.model import fleet_shape
from tests.agents import synthetic as S
from tests.factories import telemetry

LIM = Limits.of(LimitsSpec())


@pytest.mark.parametrize(
    "motion, limit",
    [
        (ShapeMotion().translated(50.0, 0.0), "limits.max_speed_m_s"),
        (ShapeMotion().translated(0.12, 0.12), "limits.max_speed_m_s"),  # 0.17 m/s together
        (ShapeMotion().rotated(math.radians(1e40)), "limits.max_rotation_deg_s"),
        (ShapeMotion().scaling(1.0, 1e300, 0.0), "scale range"),
        (ShapeMotion().scaling(1.0, 1.4, 2.0), "limits.max_scale_rate"),
        (ShapeMotion().scaling(1.0, 1.2, 0.0), "at once"),
    ],
)
def test_values_beyond_the_limits_are_refused_naming_the_limit(motion, limit):
    with pytest.raises(LimitError, match=limit.replace(".", r"\.")) as exc:
        within_limits(motion, LIM, from_scale=1.0)
    assert "\n" not in str(exc.value)


def test_clamp_cuts_every_value_down_to_the_limits():
    m = within_limits(ShapeMotion().translated(3.0, 4.0).rotated(1e3), LIM, clamp=True)
    assert math.hypot(m.vx, m.vy) == pytest.approx(LIM.max_speed_m_s) and m.vx / m.vy == pytest.approx(0.75)
    assert m.omega == pytest.approx(math.radians(LIM.max_rotation_deg_s))
    s = within_limits(ShapeMotion().scaling(1.0, 1e300, 0.0), LIM, clamp=True, from_scale=1.0)
    assert (s.scale, s.scale_target, s.scale_rate) == (1.0, LIM.max_scale, pytest.approx(LIM.max_scale_rate))
    assert within_limits(ShapeMotion().translated(0.1, 0.0), LIM) == ShapeMotion().translated(0.1, 0.0)


@pytest.mark.parametrize("field", ["vx", "vy", "omega", "scale_target"])
def test_non_finite_values_are_refused_even_with_clamp(field):
    from dataclasses import replace

    for value in (math.nan, math.inf):
        with pytest.raises(InputError, match="not a finite number"):
            within_limits(replace(ShapeMotion(), **{field: value}), LIM, clamp=True)


@pytest.mark.parametrize(
    "step, field",
    [
        ('action = "translate"\nat_s = 1\nvx_m_s = 0.5\nvy_m_s = 0', "script[0].vx_m_s"),
        ('action = "rotate"\nat_s = 1\nomega_deg_s = 45', "script[0].omega_deg_s"),
        ('action = "scale"\nat_s = 1\nfactor = 3.0', "script[0].factor"),
        ('action = "scale"\nat_s = 1\nfactor = 1.5\nover_s = 2', "script[0].over_s"),
    ],
)
def test_validate_refuses_script_steps_beyond_the_limits(tmp_path, step, field):
    path = tmp_path / "s.toml"
    path.write_text(f"[[script]]\n{step}\n")
    with pytest.raises(ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        load_scenario(path)
    res = CliRunner().invoke(app, ["validate", str(path)])
    assert res.exit_code == 2 and "Traceback" not in res.output and field in res.output, res.output
    # raising the limit in the scenario makes the same step valid
    path.write_text(
        f"[limits]\nmax_speed_m_s = 1.0\nmax_rotation_deg_s = 90\nmax_scale = 3.0\nmax_scale_rate = 1.0\n"
        f"[[script]]\n{step}\n"
    )
    load_scenario(path)


def test_the_packaged_examples_are_within_the_default_limits():
    for name in ("paper_office_motion", "paper_static_calibrated", "paper_static_uncalibrated"):
        assert Limits.of(load_scenario(name).limits) == LIM


def test_serial_numbers_wrap_and_never_lock():
    top = SEQ_MODULUS - 1
    assert seq_newer(0, top) and not seq_newer(top, 0)
    assert seq_after(top) == 0 and seq_after(5, 3) == 6 and seq_after(top, 2) == 3
    assert seq_newer(1, None) and seq_newer(0, -1)
    assert not seq_newer(7, 7)
    half = SEQ_MODULUS // 2
    assert seq_newer(half - 1, 0) and not seq_newer(half, 0)


def test_a_seq_beyond_53_bits_is_dropped_at_decoding_not_overflowed():
    dec = decoder_for_kind("op", "paper")
    cmd = OperatorCommand(
        robot=1,
        seq=2**64 - 1,
        neighbors=[2],
        sigma_translation=pack_f32([0.0]),
        sigma_rotation=pack_f32([0.0]),
        sigma_scaling=pack_f32([0.0]),
    )
    assert dec.decode(keys.op("paper", 1), encode(cmd)) is None and dec.stats.counts == {"schema": 1}


def test_the_fleet_shape_carries_the_shape_and_limits_and_no_truth():
    scn = load_scenario("paper_static_calibrated", ['formation.shape="lattice"', "formation.robots=5"])
    msg = fleet_shape(scn, 3.0)
    assert set(msgspec.structs.asdict(msg)) == {
        "fleet",
        "stamp",
        "sensor",
        "robots",
        "edges",
        "shape",
        "distances",
        "limits",
        "source",
    }
    text = msgspec.json.encode(msg).decode()
    for r in scn.robots:
        for secret in (r.range_bias_m, r.clock_offset_s, r.heading_rad, r.position_m[0]):
            assert repr(secret) not in text and f"{secret:.6f}" not in text
    model = OperatorModel.from_fleet_shape(msg)
    assert model.mismatch(OperatorModel(scn)) is None
    assert model.robot_ids == [1, 2, 3, 4, 5]
    for r in model.robot_ids:  # the same commands as from the scenario, to float32
        a, b = (
            model.command(r, ShapeMotion().translated(0.1, 0.05), 7),
            OperatorModel(scn).command(r, ShapeMotion().translated(0.1, 0.05), 7),
        )
        np.testing.assert_allclose(
            np.frombuffer(a.sigma_translation, "<f4"), np.frombuffer(b.sigma_translation, "<f4"), atol=1e-6
        )
    square = OperatorModel(load_scenario("paper_static_calibrated"))
    assert "4 robots, but the running fleet has 5" in square.mismatch(model)


def test_teleop_quit_stops_the_formation_and_keys_stop_at_the_limits():
    sent = []
    tele = Teleop(limits=Limits(max_speed_m_s=0.05))
    tele.feed(["right"] * 5 + ["up"] * 3 + ["q", "x", "right"], sent.append)
    assert sent[1].vx == pytest.approx(0.04) and sent[2].vx == sent[4].vx == pytest.approx(0.05)  # held at the limit
    assert math.hypot(sent[7].vx, sent[7].vy) == pytest.approx(0.05)  # diagonally too: the speed, not each axis
    assert (sent[-1].vx, sent[-1].vy, sent[-1].omega, sent[-1].label) == (0.0, 0.0, 0.0, "stop")
    sent.clear()
    Teleop().feed(iter(["up"]), sent.append)  # the end of input (Ctrl-D, a closed pipe) stops too
    assert [m.label for m in sent] == ["translate 0 0.02", "stop"]
    sent.clear()
    Teleop().feed(["x"], sent.append)  # quitting at rest sends nothing
    assert sent == []


def test_confirmation_names_each_robot_that_did_not_take_the_command_and_why():
    bus = InMemoryBus()
    now = [100.0]
    watch = FleetWatch(bus, "paper", now=lambda: now[0])
    bus.publish(keys.telemetry("paper", 4), encode(telemetry(4, operator_seq=3)))
    bus.publish(keys.telemetry("paper", 5), encode(telemetry(5, operator_seq=3)))
    base = watch.baseline()
    now[0] += 5.0  # robot 5 heard last 5 s ago
    bus.publish(keys.telemetry("paper", 1), encode(telemetry(1, operator_seq=42)))
    bus.publish(keys.telemetry("paper", 2), encode(telemetry(2, operator_seq=3, operator_refused={"mismatch": 1})))
    bus.publish(keys.telemetry("paper", 4), encode(telemetry(4, operator_seq=3, operator_refused={"non_finite": 2})))
    bus.publish(keys.telemetry("paper", 6), encode(telemetry(6, operator_seq=3)))
    out = watch.confirm(42, [1, 2, 3, 4, 5, 6], base, {}, 0.0, sleep=lambda s: None)
    assert not out.ok and out.confirmed == [1]
    assert "mismatch" in out.missing[2] and "malformed (non_finite x2)" in out.missing[4]
    assert out.missing[3].startswith("not running") and "5.0 s ago" in out.missing[5]
    assert "did not receive it" in out.missing[6]
    assert out.lines()[0] == "not confirmed seq=42: 5 of 6 robots did not take it"


def test_a_lapsed_lease_zeroes_sigma_and_freezes_the_scale_and_is_latched_until_a_newer_command():
    cfg = S.config(neighbors=(2, 3), guess=((1.0, 0.0), (0.0, 1.0)), operator_lease_s=2.0)
    ctl = Controller(cfg)
    z = pack_f32([0.0, 0.0])
    cmd_msg = OperatorCommand(
        robot=1,
        seq=9,
        neighbors=[2, 3],
        sigma_translation=pack_f32([0.1, 0.2]),
        sigma_rotation=z,
        sigma_scaling=pack_f32([1.0, 1.0]),
        scale=1.0,
        scale_target=1.5,
        scale_rate=0.025,
    )
    cmd = operator_input(cmd_msg)
    assert ctl.accept_operator(cmd, 50.0) is OperatorOutcome.ACCEPTED
    assert ctl.accept_operator(cmd, 51.5) is OperatorOutcome.RENEWED  # the keeper's republish
    assert ctl.operator_state(53.5) == "active" and ctl.operator_state(53.6) == "lapsed"
    assert ctl.scale_at(60.0) == (pytest.approx(1.0 + 0.025 * 3.5), 0.0)  # frozen where the lease ran out
    pos = np.array([(1.0, 0.0), (0.0, 1.0)])
    obs = Observation(pos, np.hypot(*pos.T), np.arctan2(pos[:, 1], pos[:, 0]), np.ones(2, bool), np.ones(2, bool))
    assert np.abs(ctl.step(obs, 52.0, 0.2).sigma).max() > 0.05  # held: moving
    lapsed = ctl.step(obs, 60.0, 1.0)  # sigma ramps down at max_accel_m_s2 (0.5 m/s^2): 1 s is enough
    np.testing.assert_array_equal(lapsed.sigma, [0.0, 0.0])
    # shape keeping only, at the frozen scale: u = sum zhat_j (-kappa (rho_j - s d_j))
    s_frozen = 1.0 + 0.025 * 3.5
    expected = ((-(1.0 - s_frozen)) * (-pos)).sum(axis=0)
    np.testing.assert_allclose(lapsed.velocity, expected, atol=1e-12)
    # the same command heard again (a restarted keeper republishing it) is latched: nothing moves
    assert ctl.accept_operator(cmd, 61.0) is OperatorOutcome.LATCHED
    assert ctl.operator_state(61.0) == "lapsed"
    np.testing.assert_array_equal(ctl.step(obs, 61.2, 0.2).sigma, [0.0, 0.0])
    # a newer command (an operator at the controls) is taken up, from the frozen scale
    newer = operator_input(msgspec.structs.replace(cmd_msg, seq=10))
    assert ctl.accept_operator(newer, 62.0) is OperatorOutcome.ACCEPTED
    assert ctl.operator_state(62.0) == "active" and ctl.scale_at(62.0)[0] == pytest.approx(s_frozen)
