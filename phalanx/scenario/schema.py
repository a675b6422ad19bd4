"""A scenario file as written (:class:`ScenarioFile`, every table typed, every range declared with
``msgspec.Meta``) and a resolved :class:`Scenario`, with its JSON form (``world/meta`` carries it).
Resolution is in :mod:`phalanx.scenario.resolve`, checking plain data in :mod:`phalanx.scenario.validate`."""

from __future__ import annotations

from typing import Annotated, Literal, Union

import msgspec
import numpy as np
from msgspec import Meta

from phalanx.scenario.base import Positive, Spec, Vec2
from phalanx.scenario.limits import LimitsSpec
from phalanx.scenario.network import NetworkSpec
from phalanx.scenario.port import PortSpec


class FormationSpec(Spec, frozen=True):
    """The desired shape: a named one, or a custom graph with coordinates or distances."""

    shape: Annotated[
        Literal["square", "triangle", "polygon", "lattice", "custom"],
        Meta(
            description="`square` (the paper's 4 robots, edges 1-2, 2-3, 2-4, 1-4, 3-4), `triangle`, `polygon` "
            "(zig-zag triangulated regular n-gon), `lattice` (triangular lattice, all neighbour pairs), `custom`"
        ),
    ] = "square"
    robots: (
        Annotated[
            int, Meta(ge=2, description="number of robots for `polygon` and `lattice` (default: the shape's own)")
        ]
        | None
    ) = None
    side_m: Annotated[float, Meta(gt=0, description="side (lattice spacing) of the named shapes")] = 1.0
    positions_m: Annotated[list[Vec2], Meta(description="custom: coordinates of robots 1..n [shape frame]")] | None = (
        None
    )
    edges: (
        Annotated[
            list[tuple[int, int]],
            Meta(description="custom: `[[i, j], ...]` robot ids, tail first (the sign convention of the errors)"),
        ]
        | None
    ) = None
    distances_m: (
        Annotated[
            list[Positive],
            Meta(description="custom: one per edge; alone (without `positions_m`) the shape is realised from them"),
        ]
        | None
    ) = None


class GainsSpec(Spec, frozen=True):
    kappa: Annotated[float, Meta(gt=0, description="distance-error gain", extra={"unit": "1/s"})] = 1.0
    c: Annotated[float, Meta(gt=0, description="estimator gain (the paper's c = 1)", extra={"unit": "1/s"})] = 1.0


class EdgeEstimatorSpec(Spec, frozen=True):
    """``edge = [i, j]`` is estimated ``by = [i]`` (one end) or ``by = [i, j]`` (both ends)."""

    edge: Annotated[tuple[int, int], Meta(description="an edge of the formation, robot ids")]
    by: Annotated[list[int], Meta(description="the end(s) that estimate it: `[i]`, `[j]` or `[i, j]`")]


class EstimatorSpec(Spec, frozen=True):
    mode: Annotated[
        Literal["auto", "explicit", "off"],
        Meta(description="`auto` picks a valid assignment, `explicit` uses `assignment`, `off` runs uncalibrated"),
    ] = "auto"
    assignment: Annotated[
        list[EdgeEstimatorSpec],
        Meta(description="explicit mode: `[{edge = [1, 2], by = [1]}, ...]`, one entry per edge"),
    ] = []


class RandomizeSpec(Spec, frozen=True):
    """Spreads of the seeded random defaults for robot fields left out of ``[[robots]]``."""

    position_spread_m: Annotated[
        float, Meta(ge=0, description="initial position = desired shape position + uniform(+-spread)")
    ] = 0.05
    range_bias_m: Annotated[float, Meta(ge=0, description="range bias drawn uniform(+-this)")] = 0.005
    range_scale_error: Annotated[float, Meta(ge=0, description="range scale error drawn uniform(+-this)")] = 0.002
    clock_offset_s: Annotated[float, Meta(ge=0, description="clock offset drawn uniform(0, this) (10 h)")] = 36000.0
    clock_skew: Annotated[float, Meta(ge=0, lt=0.5, description="clock skew drawn uniform(+-this) (3 %)")] = 0.03
    clock_jitter_s: Annotated[float, Meta(ge=0, description="per-tick jitter std, drawn uniform(0.5, 1) x this")] = 0.01
    guess_error_m: Annotated[
        float, Meta(ge=0, description="std of the error of each robot's a-priori guess of its neighbours")
    ] = 0.1
    rate_spread_hz: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "each robot's control rate drawn uniform(agent.rate_hz +- this), below agent.rate_hz; 0: every "
                "robot at agent.rate_hz"
            ),
        ),
    ] = 0.0


class RobotSpec(Spec, frozen=True):
    """One robot's ground truth and private parameters; any field left out is drawn from the seed."""

    id: Annotated[int, Meta(ge=1, description="robot id, 1..n")]
    position_m: Annotated[Vec2, Meta(description="initial position [world frame]")] | None = None
    heading_deg: Annotated[float, Meta(description="the body frame's fixed heading, unknown to the robot")] | None = (
        None
    )
    range_bias_m: Annotated[float, Meta(description="additive bias of every range it measures")] | None = None
    range_scale_error: Annotated[float, Meta(description="relative scale error of every range it measures")] | None = (
        None
    )
    clock_offset_s: Annotated[float, Meta(description="its clock's offset from world time")] | None = None
    clock_skew: (
        Annotated[
            float,
            Meta(
                gt=-0.5,
                description="its clock's rate error (0.01 = 1 % fast)",
                extra={"hint": "-0.5 or less would stop the clock; use a few percent"},
            ),
        ]
        | None
    ) = None
    clock_jitter_s: Annotated[float, Meta(ge=0, description="std of its tick jitter")] | None = None
    rate_hz: (
        Annotated[
            float,
            Meta(gt=0, description="its control rate (default: agent.rate_hz, spread by randomize.rate_spread_hz)"),
        ]
        | None
    ) = None
    tick_phase_s: Annotated[float, Meta(ge=0, description="its first control tick after start")] | None = None
    sweep_phase_s: Annotated[float, Meta(ge=0, description="its LIDAR's first sweep start after start")] | None = None
    guess_error_m: (
        Annotated[float, Meta(ge=0, description="std of the error of its a-priori guess of its neighbours")] | None
    ) = None


class AgentSpec(Spec, frozen=True):
    """What every robot's software is set to.

    ``profile`` picks the defaults of the fields below it: ``"phalanx"`` (robust perception,
    friction compensation at the platform's breakaway speed) or ``"paper"`` (the paper's robots
    as built: ranges taken as the scanner gives them, spikes included, and plain velocity
    commands). A field given explicitly wins over its profile's default.
    """

    rate_hz: Annotated[float, Meta(gt=0, description="control rate (the paper's 5 Hz)")] = 5.0
    lost_timeout_s: Annotated[float, Meta(gt=0, description="how long a lost neighbour is coasted on prediction")] = 2.0
    gate_m: Annotated[float, Meta(gt=0, description="association gate of perception")] = 0.3
    profile: Annotated[
        Literal["phalanx", "paper"],
        Meta(
            description=(
                "robot software: phalanx (robust perception, friction compensation) or paper (the paper's robots as "
                "built); sets the defaults of perception and friction_compensation_m_s"
            )
        ),
    ] = "phalanx"
    perception: (
        Annotated[
            Literal["robust", "paper"],
            Meta(
                description=(
                    "ranges from a scan: robust (despike, circle fit, glitch check) or paper (nearest return on the "
                    "housing, spikes included); default from profile"
                )
            ),
        ]
        | None
    ) = None
    friction_compensation_m_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description=(
                    "breakaway speed the sigma-delta friction compensator pulses at, 0 for none; default: "
                    "world.friction_deadzone_m_s (phalanx profile on the deadzone base), 0 (paper profile, or the pi "
                    "base, whose own loop executes slow commands)"
                ),
            ),
        ]
        | None
    ) = None
    friction_pulse_min_s: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "shortest friction-compensation pulse: a slower command is sent as a pulse at the breakaway speed "
                "lasting the part of the tick that makes its displacement, then a stop; at least the control "
                "period: whole-tick pulses only"
            ),
        ),
    ] = 0.02
    operator_lease_s: Annotated[
        float,
        Meta(
            gt=0,
            le=60,
            description=(
                "dead-man: an operator command not heard again (the keeper republishes it) for this long lapses; "
                "the robot drops sigma to zero and holds the shape"
            ),
        ),
    ] = 2.0


class LidarSpec(Spec, frozen=True):
    beams: Annotated[
        int, Meta(ge=8, description="beams per sweep (360: 1 degree)", extra={"hint": "the paper's LIDAR has 360"})
    ] = 360
    sweep_period_s: Annotated[float, Meta(gt=0, description="one 360 degree sweep")] = 0.2
    max_range_m: Annotated[float, Meta(gt=0, description="no return (0.0) beyond")] = 6.0
    min_range_m: Annotated[float, Meta(ge=0, description="no return (0.0) below")] = 0.15
    noise_fraction: Annotated[
        float, Meta(ge=0, description="range noise std = sqrt((fraction x range)^2 + floor^2)")
    ] = 0.002
    noise_floor_m: Annotated[float, Meta(ge=0, description="the floor of the range noise std")] = 0.0005
    outlier_probability: Annotated[
        float,
        Meta(
            ge=0, le=1, description=("chance that a beam crossing a neighbour's chassis hits it (the paper's spikes)")
        ),
    ] = 0.02


class BodySpec(Spec, frozen=True):
    """Robot geometry: the LIDAR housing (what neighbours range to) and the chassis below it."""

    sensor_radius_m: Annotated[float, Meta(gt=0, description="the LIDAR housing neighbours range to")] = 0.035
    chassis_length_m: Annotated[float, Meta(gt=0, description="chassis footprint, along the heading")] = 0.45
    chassis_width_m: Annotated[float, Meta(gt=0, description="chassis footprint, across the heading")] = 0.35
    chassis_offset_m: Annotated[float, Meta(description="the chassis is centred this far behind the sensor")] = 0.15


PI_BASE_MIN_RATE_HZ = 200.0
"""The slowest physics rate [Hz] at which the PI base's wheel-speed loop is integrated."""


class WheelLoopSpec(Spec, frozen=True):
    """The wheel-speed PI loop of a base with integral action (``world.base = "pi"``).

    The loop's drive runs the motor once it exceeds the floor's friction threshold (the breakaway
    ``world.friction_deadzone_m_s`` from rest, ``world.friction_kinetic_m_s`` or the Stribeck
    curve while moving); it is integrated on every physics tick (``world.physics_rate_hz``, at
    least 200 Hz), its integrator kept across commands and reset by the motor watchdog.
    """

    kp: Annotated[
        float, Meta(ge=0, le=10, description="proportional gain of the wheel-speed loop (drive per speed error)")
    ] = 0.5
    ki_per_s: Annotated[
        float,
        Meta(gt=0, le=100, description="integral gain of the wheel-speed loop", extra={"unit": "1/s"}),
    ] = 5.0
    motor_time_constant_s: Annotated[
        float, Meta(gt=0, le=5, description="first-order lag of the motor's speed behind the loop's drive")
    ] = 0.1
    stribeck_speed_m_s: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "width of the Stribeck curve: the threshold falls from the breakaway to the kinetic level as "
                "exp(-(speed / this)^2); 0: straight to the kinetic level once moving"
            ),
        ),
    ] = 0.0


class WorldSpec(Spec, frozen=True):
    physics_rate_hz: Annotated[
        float, Meta(gt=0, description="fixed integration rate, zero-order hold on each robot's last command")
    ] = 100.0
    max_speed_m_s: Annotated[float, Meta(gt=0, description="speed saturation")] = 1.0
    base: Annotated[
        Literal["deadzone", "pi"],
        Meta(
            description=(
                "the robots' base: deadzone (open loop: a command under the breakaway does not move the robot) or pi "
                "(a wheel-speed PI loop over the same friction: see world.pi)"
            )
        ),
    ] = "deadzone"
    friction_deadzone_m_s: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "the floor's breakaway (the paper's floor friction): on the deadzone base a commanded speed below it "
                "does not move the robot; on the pi base the motor drive must exceed it to start a robot at rest"
            ),
        ),
    ] = 0.015
    friction_kinetic_m_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description=(
                    "kinetic friction: a moving robot keeps moving while its command (deadzone base) or its drive "
                    "(pi base) is at least this, a robot at rest needs friction_deadzone_m_s; at most "
                    "friction_deadzone_m_s; default: friction_deadzone_m_s (no stiction)"
                ),
            ),
        ]
        | None
    ) = None
    pi: WheelLoopSpec = WheelLoopSpec()
    command_timeout_s: Annotated[
        float, Meta(gt=0, description="motor watchdog: a robot with no fresh command stops")
    ] = 0.6
    truth_rate_hz: Annotated[float, Meta(gt=0, description="ground-truth samples for recording")] = 20.0
    formation_offset_m: Annotated[
        Vec2, Meta(description="where the desired shape is placed for the default initial positions")
    ] = (0.0, 0.0)
    formation_rotation_deg: Annotated[
        float, Meta(description="how the desired shape is turned for the default initial positions")
    ] = 0.0
    lidar: LidarSpec = LidarSpec()
    body: BodySpec = BodySpec()


class CircleObstacle(Spec, tag="circle", tag_field="type", frozen=True):
    center_m: Annotated[Vec2, Meta(description="centre [world frame]")]
    radius_m: Annotated[float, Meta(gt=0, description="radius")]


class RectangleObstacle(Spec, tag="rectangle", tag_field="type", frozen=True):
    center_m: Annotated[Vec2, Meta(description="centre [world frame]")]
    size_m: Annotated[tuple[Positive, Positive], Meta(description="length and width")]
    angle_deg: Annotated[float, Meta(description="rotation of the length axis from the world x axis")] = 0.0


class WallObstacle(Spec, tag="wall", tag_field="type", frozen=True):
    start_m: Annotated[Vec2, Meta(description="one end [world frame]")]
    end_m: Annotated[Vec2, Meta(description="the other end [world frame]")]


Obstacle = Union[CircleObstacle, RectangleObstacle, WallObstacle]

StepTime = Annotated[float, Meta(ge=0, description="when the step takes effect (steps in time order)")]


class TranslateStep(Spec, tag="translate", tag_field="action", frozen=True):
    """From ``at_s`` on, translate the shape at (vx, vy) [m/s; shape frame]."""

    at_s: StepTime
    vx_m_s: Annotated[float, Meta(description="velocity along the shape frame's x axis")]
    vy_m_s: Annotated[float, Meta(description="velocity along the shape frame's y axis")]


class RotateStep(Spec, tag="rotate", tag_field="action", frozen=True):
    """From ``at_s`` on, rotate the shape about its centroid at ``omega_deg_s`` [deg/s]."""

    at_s: StepTime
    omega_deg_s: Annotated[float, Meta(description="turn rate about the centroid (counter-clockwise positive)")]


class ScaleStep(Spec, tag="scale", tag_field="action", frozen=True):
    """From ``at_s``, ramp the scale factor to ``factor`` over ``over_s`` seconds."""

    at_s: StepTime
    factor: Annotated[float, Meta(gt=0, description="the scale factor to reach (1 is the shape as given)")]
    over_s: Annotated[float, Meta(gt=0, description="length of the ramp")] = 5.0


class StopStep(Spec, tag="stop", tag_field="action", frozen=True):
    """At ``at_s``, stop translating and rotating (the scale stays)."""

    at_s: StepTime


ScriptStep = Union[TranslateStep, RotateStep, ScaleStep, StopStep]


class ScenarioFile(Spec, frozen=True):
    """A scenario file as written."""

    fleet: Annotated[
        str,
        Meta(
            pattern=r"^[A-Za-z0-9_-]+$",
            description="name used in every key (`phalanx/<fleet>/...`)",
            extra={"hint": "use letters, digits, - and _ only"},
        ),
    ] = "paper"
    seed: Annotated[int, Meta(ge=0, description="seeds every random default and all noise; same seed, same run")] = 1
    duration_s: Annotated[float, Meta(gt=0, description="how long `phalanx sim` / `phalanx up` run")] = 60.0
    recording_epoch_s: Annotated[
        float,
        Meta(
            ge=0,
            description=(
                "Unix time that world time 0 maps to in `phalanx sim` recordings' log time (2026-01-01 UTC by default; "
                "fixed, so the same seed gives the same times)"
            ),
        ),
    ] = 1767225600.0
    sensor: Annotated[
        Literal["lidar", "ideal"],
        Meta(
            description=(
                "`lidar`: ray-cast scans and perception; `ideal`: each robot gets its neighbours' range and bearing "
                "(bias and noise applied)"
            )
        ),
    ] = "lidar"
    formation: FormationSpec = FormationSpec()
    gains: GainsSpec = GainsSpec()
    estimators: EstimatorSpec = EstimatorSpec()
    randomize: RandomizeSpec = RandomizeSpec()
    agent: AgentSpec = AgentSpec()
    limits: LimitsSpec = LimitsSpec()
    world: WorldSpec = WorldSpec()
    port: PortSpec = PortSpec()
    robots: list[RobotSpec] = []
    obstacles: list[Obstacle] = []
    script: list[ScriptStep] = []
    network: NetworkSpec | None = None


class RobotState(Spec, frozen=True):
    """A robot after resolution: every field concrete. ``guess_m`` is its rough a-priori guess of
    each neighbour's position (in ``neighbors`` order) [m; its own body frame]."""

    id: int
    position_m: Vec2
    heading_rad: float
    range_bias_m: float
    range_scale_error: float
    clock_offset_s: float
    clock_skew: float
    clock_jitter_s: float
    rate_hz: float
    tick_phase_s: float
    sweep_phase_s: float
    neighbors: list[int]
    guess_m: list[Vec2]


class Scenario(Spec, frozen=True):
    """A resolved scenario: the file's settings plus the concrete robots and derived formation.

    ``edges`` are robot-id pairs (tail, head), ``distances_m`` the desired distances at scale 1,
    ``shape_m`` the desired shape [m; shape frame], ``estimates`` per edge (tail, head) flags.
    """

    fleet: str
    seed: int
    duration_s: float
    sensor: Literal["lidar", "ideal"]
    formation: FormationSpec
    gains: GainsSpec
    estimators: EstimatorSpec
    agent: AgentSpec
    world: WorldSpec
    obstacles: list[Obstacle]
    script: list[ScriptStep]
    robots: list[RobotState]
    shape_name: str
    shape_m: list[Vec2]
    edges: list[tuple[int, int]]
    distances_m: list[float]
    estimates: list[tuple[bool, bool]]
    source: str = ""
    limits: LimitsSpec = LimitsSpec()
    recording_epoch_s: float = 1767225600.0
    port: PortSpec = PortSpec()
    network: NetworkSpec | None = None

    @property
    def n(self) -> int:
        return len(self.robots)

    def edge_index(self) -> np.ndarray:
        """Edges as 0-based robot indices (m, 2)."""
        return np.asarray(self.edges, dtype=np.int64).reshape(-1, 2) - 1

    def shape_positions(self) -> np.ndarray:
        return np.asarray(self.shape_m, dtype=float)

    def estimates_array(self) -> np.ndarray:
        return np.asarray(self.estimates, dtype=bool).reshape(-1, 2)


def scenario_to_json(scenario: Scenario) -> str:
    """``scenario`` as msgspec JSON; without a ``[network]`` section the key is left out, so the
    text (and every recording's world/meta) is what it was before the section existed."""
    if scenario.network is None:
        data = msgspec.to_builtins(scenario)
        del data["network"]
        return msgspec.json.encode(data).decode()
    return msgspec.json.encode(scenario).decode()


def scenario_from_json(text: str) -> Scenario:
    """The :class:`Scenario` of ``text`` (:func:`scenario_to_json`). A recording made before robots
    had rates of their own (no ``robots[].rate_hz``) gets the fleet's ``agent.rate_hz``, which is
    what its robots ran at."""
    data = msgspec.json.decode(text)
    if isinstance(data, dict) and isinstance(data.get("robots"), list):
        agent = data.get("agent")
        fleet_rate = agent.get("rate_hz", AgentSpec().rate_hz) if isinstance(agent, dict) else AgentSpec().rate_hz
        for robot in data["robots"]:
            if isinstance(robot, dict):
                robot.setdefault("rate_hz", fleet_rate)
    return msgspec.convert(data, type=Scenario)
