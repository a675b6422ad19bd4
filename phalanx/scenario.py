"""Scenario files: TOML decoded into typed Structs, validated, then resolved once.

``load_scenario(path_or_name, overrides)`` reads the file (or a packaged example by name),
applies ``--set dotted.key=value`` overrides, decodes with unknown fields forbidden and every
range declared on the schema (``Annotated[..., Meta(...)]``), fills seeded random defaults,
builds the desired shape, checks rigidity and the estimator assignment, and returns a frozen
:class:`Scenario`. Every problem raises :class:`phalanx.errors.ScenarioError` naming the field,
the value and the fix.

Units are in the field names (``_m``, ``_s``, ``_deg``, ``_hz``); frames: robot positions are
in the world frame, shape positions in the shape frame (centroid at 0).

Adding a field: give it a type, a default and a ``Meta`` with its range and a one-line
``description`` (``extra={"hint": ...}`` adds advice to its range error, ``extra={"unit": ...}``
names a unit its name does not carry), then regenerate docs/SCENARIOS.md with
``phalanx validate --fields --write-doc docs/SCENARIOS.md``. Rules that tie two fields together go in
:func:`resolve`, raising ``ScenarioError`` the same way.
"""

from __future__ import annotations

import math
import re
import shutil
import tomllib
import typing
from collections.abc import Sequence
from functools import cache
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import msgspec
import msgspec.inspect as mi
import numpy as np
from msgspec import Meta

from phalanx.core import assignment as core_assignment
from phalanx.core import shapes as core_shapes
from phalanx.core.motion import motion_basis, scale_ramp
from phalanx.errors import AssignmentError, InputError, ScenarioError, ShapeError

Vec2 = tuple[float, float]
Positive = Annotated[float, Meta(gt=0)]


class _Spec(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class FormationSpec(_Spec, frozen=True):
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


class GainsSpec(_Spec, frozen=True):
    kappa: Annotated[float, Meta(gt=0, description="distance-error gain", extra={"unit": "1/s"})] = 1.0
    c: Annotated[float, Meta(gt=0, description="estimator gain (the paper's c = 1)", extra={"unit": "1/s"})] = 1.0


class EdgeEstimatorSpec(_Spec, frozen=True):
    """``edge = [i, j]`` is estimated ``by = [i]`` (one end) or ``by = [i, j]`` (both ends)."""

    edge: Annotated[tuple[int, int], Meta(description="an edge of the formation, robot ids")]
    by: Annotated[list[int], Meta(description="the end(s) that estimate it: `[i]`, `[j]` or `[i, j]`")]


class EstimatorSpec(_Spec, frozen=True):
    mode: Annotated[
        Literal["auto", "explicit", "off"],
        Meta(description="`auto` picks a valid assignment, `explicit` uses `assignment`, `off` runs uncalibrated"),
    ] = "auto"
    assignment: Annotated[
        list[EdgeEstimatorSpec],
        Meta(description="explicit mode: `[{edge = [1, 2], by = [1]}, ...]`, one entry per edge"),
    ] = []


class RandomizeSpec(_Spec, frozen=True):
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


class RobotSpec(_Spec, frozen=True):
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
    tick_phase_s: Annotated[float, Meta(ge=0, description="its first control tick after start")] | None = None
    sweep_phase_s: Annotated[float, Meta(ge=0, description="its LIDAR's first sweep start after start")] | None = None
    guess_error_m: (
        Annotated[float, Meta(ge=0, description="std of the error of its a-priori guess of its neighbours")] | None
    ) = None


class AgentSpec(_Spec, frozen=True):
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
                    "world.friction_deadzone_m_s (phalanx), 0 (paper)"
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


class LimitsSpec(_Spec, frozen=True):
    """How fast the operator may move the shape: what the LIDAR and perception can follow.

    Measured in the LIDAR sim (tests/sim/test_limits_sim.py): the paper's square holds its shape
    within 3 cm under each of these maxima (translating and turning at once, then scaling over the
    whole range), 3 s after each change; a stop from full speed and turn peaks near 3.6 cm for
    under 3 s. The scale ramps on every robot's own (skewed) clock, so the scale rate is the
    tightest of them. ``phalanx validate`` refuses script steps beyond
    them, the operator's verbs and teleop refuse (or with ``--clamp`` cut down) commands beyond
    them, and every robot clamps whatever arrives to them.
    """

    max_speed_m_s: Annotated[float, Meta(gt=0, le=10, description="centroid translation speed")] = 0.15
    max_rotation_deg_s: Annotated[float, Meta(gt=0, le=360, description="turn rate about the centroid")] = 10.0
    max_scale_rate: Annotated[
        float, Meta(gt=0, le=10, description="how fast the scale factor may change", extra={"unit": "1/s"})
    ] = 0.025
    min_scale: Annotated[float, Meta(gt=0, description="smallest scale factor")] = 0.75
    max_scale: Annotated[
        float,
        Meta(
            gt=0,
            description="largest scale factor",
            extra={"hint": "the longest edge times max_scale must stay within the LIDAR's range"},
        ),
    ] = 1.5


ROS_NAME = r"^(/?[A-Za-z{][A-Za-z0-9_{}]*)(/[A-Za-z{][A-Za-z0-9_{}]*)*$"
"""A ROS 2 topic or namespace name (``{robot}`` stands for the robot's id)."""


class Ros2PortSpec(_Spec, frozen=True):
    """The ROS 2 port (``[port] kind = "ros2"``): LaserScan in, Twist out, over rmw_zenoh.

    Topic names may hold ``{robot}``, replaced by the robot's id; a relative name is put under
    ``namespace``. docs/ROBOTS.md has the key expressions and QoS this speaks.
    """

    domain_id: Annotated[
        int, Meta(ge=0, le=232, description="ROS_DOMAIN_ID of the robots' ROS 2 graph (the first key chunk)")
    ] = 0
    namespace: Annotated[
        str,
        Meta(
            pattern=r"^(/[A-Za-z{][A-Za-z0-9_{}]*)*$",
            description="ROS namespace put in front of relative topic names, e.g. `/lab`; empty for none",
        ),
    ] = ""
    scan_topic: Annotated[
        str, Meta(pattern=ROS_NAME, description="the sensor_msgs/msg/LaserScan topic the agent subscribes")
    ] = "/robot{robot}/scan"
    cmd_vel_topic: Annotated[str, Meta(pattern=ROS_NAME, description="the velocity topic the agent publishes")] = (
        "/robot{robot}/cmd_vel"
    )
    twist_stamped: Annotated[
        bool, Meta(description="publish geometry_msgs/msg/TwistStamped instead of geometry_msgs/msg/Twist")
    ] = False
    base_frame: Annotated[
        str, Meta(description="frame_id of TwistStamped commands and of the stand-in's odometry child frame")
    ] = "base_link"
    scan_frames: Annotated[
        list[str],
        Meta(
            description=(
                "frame_ids a scan may carry (frames aligned with the base); a scan in another frame is dropped and "
                "counted; empty accepts any"
            )
        ),
    ] = []
    key_format: Annotated[
        Literal["rmw_zenoh", "bridge"],
        Meta(
            description=(
                "`rmw_zenoh`: ROS 2's Zenoh middleware (`<domain>/<topic>/<type>/<hash>`, attachments, liveliness); "
                "`bridge`: zenoh-bridge-ros2dds (`<topic>` alone, plain CDR)"
            )
        ),
    ] = "rmw_zenoh"
    reliability: Annotated[
        Literal["reliable", "best_effort"], Meta(description="QoS reliability the agent's endpoints declare")
    ] = "reliable"
    durability: Annotated[
        Literal["volatile", "transient_local"], Meta(description="QoS durability the agent's endpoints declare")
    ] = "volatile"
    depth: Annotated[int, Meta(ge=1, le=1000, description="QoS history depth (keep last) the endpoints declare")] = 10
    scan_timeout_s: Annotated[
        float, Meta(gt=0, description="no scan for this long: the lidar link is lost and the robot is stopped")
    ] = 1.0


class SerialPortSpec(_Spec, frozen=True):
    """The serial port (``[port] kind = "serial"``): an RPLIDAR A1/A2 and a motor controller
    speaking Phalanx's motor line protocol (docs/ROBOTS.md)."""

    lidar_device: Annotated[str, Meta(min_length=1, description="the RPLIDAR's serial device")] = "/dev/ttyUSB0"
    lidar_baud: Annotated[
        int, Meta(gt=0, description="the RPLIDAR's baud rate", extra={"hint": "A1 and A2: 115200; A2M8-R4+: 256000"})
    ] = 115200
    lidar_yaw_deg: Annotated[
        float, Meta(description="the LIDAR's 0 degree mark, counter-clockwise from the robot's forward axis")
    ] = 0.0
    beams: Annotated[int, Meta(ge=8, le=8192, description="beams the revolution is binned into (360: 1 degree)")] = 360
    motor_device: Annotated[str, Meta(min_length=1, description="the motor controller's serial device")] = (
        "/dev/ttyACM0"
    )
    motor_baud: Annotated[int, Meta(gt=0, description="the motor controller's baud rate")] = 115200
    motor_watchdog_ms: Annotated[
        int,
        Meta(
            ge=50,
            le=5000,
            description="the controller stops the wheels when no set-point came for this long",
            extra={"unit": "ms"},
        ),
    ] = 500
    scan_timeout_s: Annotated[
        float, Meta(gt=0, description="no revolution for this long: the lidar link is lost and the robot is stopped")
    ] = 1.0


class PortSpec(_Spec, frozen=True):
    """Where every agent's scans come from and its velocity goes (docs/ROBOTS.md)."""

    kind: Annotated[
        Literal["world", "ros2", "serial"],
        Meta(
            description=(
                "`world`: the Phalanx world server; `ros2`: a ROS 2 robot over rmw_zenoh; `serial`: an RPLIDAR and a "
                "motor controller on serial lines"
            )
        ),
    ] = "world"
    ros2: Ros2PortSpec = Ros2PortSpec()
    serial: SerialPortSpec = SerialPortSpec()


class LidarSpec(_Spec, frozen=True):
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


class BodySpec(_Spec, frozen=True):
    """Robot geometry: the LIDAR housing (what neighbours range to) and the chassis below it."""

    sensor_radius_m: Annotated[float, Meta(gt=0, description="the LIDAR housing neighbours range to")] = 0.035
    chassis_length_m: Annotated[float, Meta(gt=0, description="chassis footprint, along the heading")] = 0.45
    chassis_width_m: Annotated[float, Meta(gt=0, description="chassis footprint, across the heading")] = 0.35
    chassis_offset_m: Annotated[float, Meta(description="the chassis is centred this far behind the sensor")] = 0.15


class WorldSpec(_Spec, frozen=True):
    physics_rate_hz: Annotated[
        float, Meta(gt=0, description="fixed integration rate, zero-order hold on each robot's last command")
    ] = 100.0
    max_speed_m_s: Annotated[float, Meta(gt=0, description="speed saturation")] = 1.0
    friction_deadzone_m_s: Annotated[
        float,
        Meta(ge=0, description=("commanded speeds below this do not move the robot (the paper's floor friction)")),
    ] = 0.015
    friction_kinetic_m_s: (
        Annotated[
            float,
            Meta(
                ge=0,
                description=(
                    "stiction: a moving robot keeps moving while its command is at least this (kinetic friction), "
                    "a robot at rest needs friction_deadzone_m_s; at most friction_deadzone_m_s; default: "
                    "friction_deadzone_m_s (a hard dead-zone, no stiction)"
                ),
            ),
        ]
        | None
    ) = None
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


class CircleObstacle(_Spec, tag="circle", tag_field="type", frozen=True):
    center_m: Annotated[Vec2, Meta(description="centre [world frame]")]
    radius_m: Annotated[float, Meta(gt=0, description="radius")]


class RectangleObstacle(_Spec, tag="rectangle", tag_field="type", frozen=True):
    center_m: Annotated[Vec2, Meta(description="centre [world frame]")]
    size_m: Annotated[tuple[Positive, Positive], Meta(description="length and width")]
    angle_deg: Annotated[float, Meta(description="rotation of the length axis from the world x axis")] = 0.0


class WallObstacle(_Spec, tag="wall", tag_field="type", frozen=True):
    start_m: Annotated[Vec2, Meta(description="one end [world frame]")]
    end_m: Annotated[Vec2, Meta(description="the other end [world frame]")]


Obstacle = Union[CircleObstacle, RectangleObstacle, WallObstacle]

StepTime = Annotated[float, Meta(ge=0, description="when the step takes effect (steps in time order)")]


class TranslateStep(_Spec, tag="translate", tag_field="action", frozen=True):
    """From ``at_s`` on, translate the shape at (vx, vy) [m/s; shape frame]."""

    at_s: StepTime
    vx_m_s: Annotated[float, Meta(description="velocity along the shape frame's x axis")]
    vy_m_s: Annotated[float, Meta(description="velocity along the shape frame's y axis")]


class RotateStep(_Spec, tag="rotate", tag_field="action", frozen=True):
    """From ``at_s`` on, rotate the shape about its centroid at ``omega_deg_s`` [deg/s]."""

    at_s: StepTime
    omega_deg_s: Annotated[float, Meta(description="turn rate about the centroid (counter-clockwise positive)")]


class ScaleStep(_Spec, tag="scale", tag_field="action", frozen=True):
    """From ``at_s``, ramp the scale factor to ``factor`` over ``over_s`` seconds."""

    at_s: StepTime
    factor: Annotated[float, Meta(gt=0, description="the scale factor to reach (1 is the shape as given)")]
    over_s: Annotated[float, Meta(gt=0, description="length of the ramp")] = 5.0


class StopStep(_Spec, tag="stop", tag_field="action", frozen=True):
    """At ``at_s``, stop translating and rotating (the scale stays)."""

    at_s: StepTime


ScriptStep = Union[TranslateStep, RotateStep, ScaleStep, StopStep]


class ScenarioFile(_Spec, frozen=True):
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


class RobotState(_Spec, frozen=True):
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
    tick_phase_s: float
    sweep_phase_s: float
    neighbors: list[int]
    guess_m: list[Vec2]


class Scenario(_Spec, frozen=True):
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


class AgentConfig(_Spec, frozen=True):
    """Everything robot ``robot`` may know: nothing of other robots' truth.

    Per-neighbour lists follow ``neighbors`` (robot ids): desired distance at scale 1 [m],
    whether it estimates the edge, the a-priori guess [m; its body frame], and its sign
    convention ``edges`` (tail, head) for reports.
    """

    fleet: str
    robot: int
    neighbors: list[int]
    edges: list[tuple[int, int]]
    distances_m: list[float]
    estimates: list[bool]
    guess_m: list[Vec2]
    kappa: float
    c: float
    rate_hz: float
    clock_offset_s: float
    clock_skew: float
    clock_jitter_s: float
    tick_phase_s: float
    lost_timeout_s: float
    gate_m: float
    sensor: Literal["lidar", "ideal"]
    sensor_radius_m: float
    max_range_m: float
    seed: int
    friction_compensation_m_s: float = 0.0
    friction_pulse_min_s: float = 0.02
    operator_lease_s: float = 2.0
    limits: LimitsSpec = LimitsSpec()
    max_sigma_m_s: float | None = None
    max_motion_m_s: float | None = None
    perception: Literal["robust", "paper"] = "robust"
    port: PortSpec = PortSpec()


def max_sigma_norm(scenario: Scenario, robot: int) -> float:
    """The largest ``|sigma|`` [m/s] robot ``robot`` can be given within ``scenario.limits``.

    ``sigma = B_t (vx, vy) + s omega b_r + s' b_s`` (:mod:`phalanx.core.motion`), so
    ``|sigma| <= |B_t| v_max + s_max |b_r| omega_max + s'_max |b_s|``, plus 2 % for the float32
    rounding on the wire. What a robot clamps its sigma to.
    """
    lim = scenario.limits
    b = motion_basis(scenario.edge_index(), scenario.shape_positions()).per_robot[robot - 1]
    bound = (
        np.linalg.norm(b[:, :2], 2) * lim.max_speed_m_s
        + lim.max_scale * np.linalg.norm(b[:, 2]) * math.radians(lim.max_rotation_deg_s)
        + lim.max_scale_rate * np.linalg.norm(b[:, 3])
    )
    return float(bound * 1.02 + 1e-6)


def max_motion_speed(scenario: Scenario, robot: int) -> float:
    """The fastest robot ``robot`` moves at the desired shape under ``scenario.limits`` [m/s]:
    ``v_max + (s_max omega_max + s'_max) |r_i|`` with ``r_i`` its offset from the centroid at
    scale 1, plus 5 %. What a robot clamps the operator's part of its command (``sum sigma zhat``) to."""
    lim = scenario.limits
    p = scenario.shape_positions()
    r = float(np.linalg.norm(p[robot - 1] - p.mean(axis=0)))
    v = lim.max_speed_m_s + (lim.max_scale * math.radians(lim.max_rotation_deg_s) + lim.max_scale_rate) * r
    return float(v * 1.05 + 1e-6)


def agent_software(scenario: Scenario) -> tuple[Literal["robust", "paper"], float]:
    """``(perception mode, friction compensation breakaway speed [m/s])`` of the scenario's robots.

    Explicit ``agent`` fields win; otherwise the profile decides: ``"phalanx"`` compensates at
    the platform's own breakaway speed (``world.friction_deadzone_m_s``: a robot knows its base,
    and a base without friction gets no compensation), ``"paper"`` sends plain commands.
    """
    a = scenario.agent
    perception: Literal["robust", "paper"] = a.perception or ("paper" if a.profile == "paper" else "robust")
    if a.friction_compensation_m_s is not None:
        breakaway = a.friction_compensation_m_s
    else:
        breakaway = 0.0 if a.profile == "paper" else scenario.world.friction_deadzone_m_s
    return perception, float(breakaway)


def agent_config(scenario: Scenario, robot: int) -> AgentConfig:
    """The private configuration of robot ``robot`` (id), derived from a resolved scenario."""
    ids = [r.id for r in scenario.robots]
    if robot not in ids:
        raise ScenarioError("--id", f"robot {robot} is not in the fleet (robots 1-{len(ids)}); pick one of them")
    r = scenario.robots[robot - 1]
    perception, breakaway = agent_software(scenario)
    dist, est, edges = [], [], []
    for j in r.neighbors:
        for k, (a, b) in enumerate(scenario.edges):
            if {a, b} == {robot, j}:
                dist.append(scenario.distances_m[k])
                est.append(scenario.estimates[k][0 if a == robot else 1])
                edges.append((a, b))
    return AgentConfig(
        fleet=scenario.fleet,
        robot=robot,
        neighbors=list(r.neighbors),
        edges=edges,
        distances_m=dist,
        estimates=est,
        guess_m=list(r.guess_m),
        kappa=scenario.gains.kappa,
        c=scenario.gains.c,
        rate_hz=scenario.agent.rate_hz,
        clock_offset_s=r.clock_offset_s,
        clock_skew=r.clock_skew,
        clock_jitter_s=r.clock_jitter_s,
        tick_phase_s=r.tick_phase_s,
        lost_timeout_s=scenario.agent.lost_timeout_s,
        gate_m=scenario.agent.gate_m,
        friction_compensation_m_s=breakaway,
        friction_pulse_min_s=scenario.agent.friction_pulse_min_s,
        perception=perception,
        operator_lease_s=scenario.agent.operator_lease_s,
        limits=scenario.limits,
        max_sigma_m_s=max_sigma_norm(scenario, robot),
        max_motion_m_s=max_motion_speed(scenario, robot),
        sensor=scenario.sensor,
        sensor_radius_m=scenario.world.body.sensor_radius_m,
        max_range_m=scenario.world.lidar.max_range_m,
        seed=scenario.seed * 1000 + robot,
        port=port_for_robot(scenario.port, robot),
    )


def ros_topic(namespace: str, topic: str, robot: int) -> str:
    """The fully qualified ROS 2 name of ``topic`` for robot ``robot`` (id): ``{robot}`` replaced,
    a relative name put under ``namespace``. ``ros_topic("/lab", "robot{robot}/scan", 2)`` is
    ``/lab/robot2/scan``."""
    name = topic.replace("{robot}", str(robot))
    if name.startswith("/"):
        return name
    return f"{namespace.replace('{robot}', str(robot))}/{name}"


def port_for_robot(port: PortSpec, robot: int) -> PortSpec:
    """``port`` as robot ``robot`` (id) uses it: its ROS 2 topics fully qualified and its own."""
    ros2 = port.ros2
    resolved = msgspec.structs.replace(
        ros2,
        namespace=ros2.namespace.replace("{robot}", str(robot)),
        scan_topic=ros_topic(ros2.namespace, ros2.scan_topic, robot),
        cmd_vel_topic=ros_topic(ros2.namespace, ros2.cmd_vel_topic, robot),
    )
    return msgspec.structs.replace(port, ros2=resolved)


# ---------------------------------------------------------------- packaged examples

DEFAULT_EXAMPLE = "paper_static_calibrated"
"""The example every command runs when it is given no scenario: the paper's calibrated square."""


def _examples_dir() -> Traversable:
    return resources.files("phalanx") / "examples"


def example_names() -> list[str]:
    """The packaged example scenarios, by name (file stem), sorted."""
    return sorted(p.name[: -len(".toml")] for p in _examples_dir().iterdir() if p.name.endswith(".toml"))


def example_path(name: str) -> Path:
    """The file of the packaged example ``name`` (``.toml`` optional)."""
    stem = name.removesuffix(".toml")
    path = _examples_dir() / f"{stem}.toml"
    if not path.is_file():
        raise ScenarioError(
            "(scenario)", f"{name!r} is not a packaged example; choose one of: {', '.join(example_names())}"
        )
    return Path(str(path))


def find_scenario(ref: str | Path | None = None) -> Path:
    """The file a scenario argument names: an existing path, else a packaged example's name.

    ``None`` is the default example, :data:`DEFAULT_EXAMPLE`.
    """
    if ref is None or str(ref) == "":
        return example_path(DEFAULT_EXAMPLE)
    path = Path(ref)
    if path.is_file():
        return path
    if path.is_dir():
        raise ScenarioError(
            "(file)",
            "is a directory; name a scenario TOML file or a packaged example (`phalanx examples` lists them)",
            str(path),
        )
    names = example_names()
    stem = path.name.removesuffix(".toml")
    if stem in names:
        if len(path.parts) == 1:
            return example_path(stem)
        raise ScenarioError(
            "(file)",
            f"cannot read: no such file; to run the packaged example of that name, give just {stem!r}",
            str(path),
        )
    raise ScenarioError(
        "(file)",
        f"cannot read: no such file, and no packaged example has that name; give a file or one of: {', '.join(names)}",
        str(path),
    )


def default_scenario_path() -> Path:
    """The packaged default example's file (the paper's calibrated static square)."""
    return find_scenario(None)


def example_summary(name: str) -> str:
    """The first line of the packaged example's leading comment."""
    first = example_path(name).read_text().splitlines()[:1] or [""]
    text = first[0].lstrip("#").strip()
    return text if text.endswith((".", ")")) or not text else text.rstrip(",;:") + " ..."


def copy_examples(dest: str | Path) -> list[Path]:
    """Copy every packaged example into directory ``dest`` (created if missing); never overwrites."""
    out = Path(dest)
    targets = [(example_path(name), out / f"{name}.toml") for name in example_names()]
    taken = [t for _, t in targets if t.exists()]
    if taken:
        raise InputError(f"{taken[0]} exists; remove it or copy into another directory")
    out.mkdir(parents=True, exist_ok=True)
    for src, dst in targets:
        shutil.copyfile(src, dst)
    return [dst for _, dst in targets]


# ---------------------------------------------------------------- loading and overrides


def load_scenario(path: str | Path | None = None, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override, validate and resolve a scenario: a file, or a packaged example by name
    (see :func:`find_scenario`; ``None`` is the default example)."""
    p = find_scenario(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError("(file)", f"cannot read it: {exc.strerror}; check the path", str(p)) from None
    return resolve(parse_scenario_file(text, str(p), overrides), source=str(p))


def _apply_override(data: dict[str, Any], assignment: str, source: str) -> None:
    if "=" not in assignment:
        raise ScenarioError("--set", f"{assignment!r} is not key=value; write e.g. --set gains.c=1.0", source)
    key, raw = assignment.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = key.split(".")
    node: Any = data
    for depth, part in enumerate(parts[:-1]):
        if part == "robots" and depth == 0:
            continue
        if depth == 1 and parts[0] == "robots":
            try:
                rid = int(part)
            except ValueError:
                raise ScenarioError(
                    key, f"robot {part!r} is not a robot id; write e.g. robots.2.range_bias_m=0.004", source
                ) from None
            robots = data.setdefault("robots", [])
            match = [r for r in robots if isinstance(r, dict) and r.get("id") == rid]
            if match:
                node = match[0]
            else:
                node = {"id": rid}
                robots.append(node)
            continue
        nxt = node.get(part) if isinstance(node, dict) else None
        if nxt is None:
            nxt = {}
            node[part] = nxt
        if not isinstance(nxt, dict):
            raise ScenarioError(key, f"{part!r} is a value, not a section; cannot set {key}", source)
        node = nxt
    node[parts[-1]] = value


# A path into a scenario is a tuple of field names (str) and list indices (int); a [[robots]]
# entry is named by its id, ``robots.2.range_bias_m`` (the address ``--set`` takes), unless its id
# is itself the problem: ``robots[0].id``.


def _dotted(path: tuple[Any, ...]) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def _item_path(path: tuple[Any, ...], k: int, item: Any) -> tuple[Any, ...]:
    if path == ("robots",) and isinstance(item, dict):
        rid = item.get("id")
        if isinstance(rid, int) and not isinstance(rid, bool) and rid >= 1:
            return ("robots", str(rid))
    return (*path, k)


def _check_finite(obj: Any, path: tuple[Any, ...], source: str) -> None:
    """NaN and infinity are refused everywhere (TOML allows them; no field means them)."""
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ScenarioError(_dotted(path), f"{obj!r} is not a finite number; give a real value", source)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, (*path, str(k)), source)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, _item_path(path, i, v), source)


def parse_scenario_file(text: str, source: str = "<scenario>", overrides: Sequence[str] = ()) -> ScenarioFile:
    """Decode TOML text (plus overrides) into a :class:`ScenarioFile`, or raise ``ScenarioError``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("(file)", f"not valid TOML: {exc}", source) from None
    for item in overrides:
        _apply_override(data, item, source)
    return decode_scenario_data(data, source)


def decode_scenario_data(data: dict[str, Any], source: str = "<scenario>") -> ScenarioFile:
    """Check plain data (a TOML document's tables) against the schema and decode it.

    msgspec decodes; when it refuses, :func:`_locate` walks the schema (``msgspec.inspect``) over
    the same data to find the first bad field and say what it must be, so no error message
    depends on msgspec's wording.
    """
    _check_finite(data, (), source)
    try:
        return msgspec.convert(data, ScenarioFile)
    except msgspec.ValidationError as exc:
        _locate(data, _schema(), (), None, source)
        raise ScenarioError(
            "(file)", f"does not fit the scenario schema (msgspec: {exc}); see phalanx validate --help", source
        ) from None


@cache
def _schema() -> mi.StructType:
    return typing.cast(mi.StructType, mi.type_info(ScenarioFile))  # a Struct type inspects as StructType


# ---- the schema walk (runs only on data msgspec refused)

_KIND: list[tuple[type | tuple[type, ...], str]] = [
    (bool, "a boolean"),
    (int, "an integer"),
    (float, "a number"),
    (str, "a string"),
    ((list, tuple), "an array"),
    (dict, "a table"),
]


def _kind(value: Any) -> str:
    for cls, name in _KIND:
        if isinstance(value, cls):
            return name
    return f"a {type(value).__name__}"


def toml_literal(value: Any) -> str:
    """``value`` as it is written in a scenario file (messages and the generated field reference)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_literal(v) for v in value) + "]"
    return repr(value)


def _num(x: float) -> str:
    return f"{x:g}"


def bounds_text(t: Any) -> str:
    """A numeric type's range in words: ``greater than 0``, ``between 0 and 1``, ``at least 8``."""
    if t.ge is not None and t.le is not None:
        return f"between {_num(t.ge)} and {_num(t.le)}"
    words = [(t.ge, "at least"), (t.gt, "greater than"), (t.le, "at most"), (t.lt, "less than")]
    return " and ".join(f"{word} {_num(v)}" for v, word in words if v is not None)


def type_text(t: Any) -> str:
    """A schema type in words, as the scenario docs and errors name it."""
    t = t.type if isinstance(t, mi.Metadata) else t
    if isinstance(t, mi.FloatType):
        return "number"
    if isinstance(t, mi.IntType):
        return "integer"
    if isinstance(t, mi.StrType):
        return "string"
    if isinstance(t, mi.BoolType):
        return "boolean"
    if isinstance(t, mi.LiteralType):
        return " | ".join(toml_literal(v) for v in t.values)
    if isinstance(t, mi.TupleType):
        if len(t.item_types) == 2 and all(isinstance(_bare(i), mi.FloatType) for i in t.item_types):
            return "[x, y]"
        return "[" + ", ".join(type_text(i) for i in t.item_types) + "]"
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        item = type_text(t.item_type)
        if item.startswith("table"):
            return "array of tables"
        return f"array of {item}s" if item in ("number", "integer", "string", "boolean") else f"array of {item}"
    if isinstance(t, mi.StructType):
        return "table"
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        if members and all(isinstance(m, mi.StructType) and m.tag_field for m in members):
            return "table (" + " | ".join(str(m.tag) for m in members if isinstance(m, mi.StructType)) + ")"
        return " or ".join(type_text(m) for m in members)
    return "value"


def _bare(t: Any) -> Any:
    return t.type if isinstance(t, mi.Metadata) else t


def _example(t: Any) -> str:
    t = _bare(t)
    if isinstance(t, (mi.FloatType, mi.IntType)):
        lo = t.ge if t.ge is not None else t.gt
        hi = t.le if t.le is not None else t.lt
        v: float = 0 if lo is None and hi is None and isinstance(t, mi.FloatType) else 1
        if t.ge is not None and v < t.ge:
            v = t.ge
        if t.gt is not None and v <= t.gt:
            v = t.gt + 1
        if hi is not None and v >= hi:
            v = (lo + hi) / 2 if lo is not None else hi - 1
        return str(int(v)) if isinstance(t, mi.IntType) else _num(float(v)) if v != int(v) else f"{float(v):.1f}"
    if isinstance(t, mi.StrType):
        return '"name"'
    if isinstance(t, mi.BoolType):
        return "true"
    if isinstance(t, mi.LiteralType):
        return toml_literal(t.values[0])
    if isinstance(t, mi.TupleType):
        return "[" + ", ".join(_example(i) for i in t.item_types) + "]"
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        return "[" + _example(t.item_type) + "]"
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        return _example(members[0]) if members else "..."
    return "..."


def declared_choices(cls: type, name: str) -> tuple[Any, ...] | None:
    """A Literal field's values in the order its Struct declares them (``msgspec.inspect`` sorts them)."""
    stack = [typing.get_type_hints(cls, include_extras=True)[name]]
    while stack:
        hint = stack.pop()
        if typing.get_origin(hint) is Literal:
            return typing.get_args(hint)
        stack.extend(typing.get_args(hint))
    return None


def _locate(
    value: Any, t: Any, path: tuple[Any, ...], field: mi.Field | None, source: str, owner: type | None = None
) -> None:
    """Raise ``ScenarioError`` for the first place in ``value`` that type ``t`` refuses; else return."""
    hint = ""
    if isinstance(t, mi.Metadata):
        hint = (t.extra or {}).get("hint", "")
        t = t.type
    where = _dotted(path)
    name = field.encode_name if field is not None else where
    has_default = field is not None and field.default is not msgspec.NODEFAULT and field.default is not None
    default = f" (default {toml_literal(field.default)})" if has_default and field is not None else ""
    example = toml_literal(field.default) if has_default and field is not None else _example(t)

    def wrong_type(expected: str) -> ScenarioError:
        fix = f"write e.g. {name} = {example}" if field is not None else f"give e.g. {example}"
        if expected == "an array of tables":
            fix = f"write [[{name}]] tables"
        return ScenarioError(where, f"{toml_literal(value)} is {_kind(value)}, not {expected}; {fix}", source)

    if isinstance(t, mi.AnyType):
        return
    if isinstance(t, mi.NoneType):
        if value is not None:
            raise wrong_type("empty")
        return
    if isinstance(t, mi.StructType):
        _locate_struct(value, t, path, source)
        return
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        if value is None and len(members) < len(t.types):
            return
        tagged = [m for m in members if isinstance(m, mi.StructType) and m.tag_field]
        if tagged and len(tagged) == len(members):
            if not isinstance(value, dict):
                raise wrong_type("a table")
            tag_field = tagged[0].tag_field
            tags = {m.tag: m for m in tagged}
            choices = ", ".join(str(k) for k in tags)
            if tag_field not in value:
                raise ScenarioError(
                    _dotted((*path, tag_field)), f"missing; set {tag_field} to one of: {choices}", source
                )
            if value[tag_field] not in tags:
                raise ScenarioError(
                    _dotted((*path, tag_field)), f"{toml_literal(value[tag_field])} is not one of: {choices}", source
                )
            _locate_struct(value, tags[value[tag_field]], path, source)
            return
        if len(members) == 1:
            _locate(value, _with_hint(members[0], hint), path, field, source, owner)
        return
    if isinstance(t, mi.LiteralType):
        if value not in t.values or isinstance(value, bool) != any(isinstance(v, bool) for v in t.values):
            allowed = (
                declared_choices(owner, field.name) if owner is not None and field is not None else None
            ) or t.values
            raise ScenarioError(
                where, f"{toml_literal(value)} is not one of: {', '.join(str(v) for v in allowed)}", source
            )
        return
    if isinstance(t, mi.BoolType):
        if not isinstance(value, bool):
            raise wrong_type("true or false")
        return
    if isinstance(t, (mi.IntType, mi.FloatType)):
        is_int = isinstance(t, mi.IntType)
        ok = isinstance(value, int) if is_int else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok:
            raise wrong_type("an integer" if is_int else "a number")
        low = (t.ge is not None and value < t.ge) or (t.gt is not None and value <= t.gt)
        high = (t.le is not None and value > t.le) or (t.lt is not None and value >= t.lt)
        if low or high:
            raise ScenarioError(
                where,
                f"{toml_literal(value)} must be {bounds_text(t)}{default}" + (f"; {hint}" if hint else ""),
                source,
            )
        if t.multiple_of is not None and value % t.multiple_of:
            raise ScenarioError(
                where, f"{toml_literal(value)} must be a multiple of {_num(t.multiple_of)}{default}", source
            )
        return
    if isinstance(t, mi.StrType):
        if not isinstance(value, str):
            raise wrong_type("a string")
        short = t.min_length is not None and len(value) < t.min_length
        long = t.max_length is not None and len(value) > t.max_length
        if short or long or (t.pattern is not None and re.search(t.pattern, value) is None):
            rule = hint or (
                f"it must match {t.pattern}" if t.pattern else f"give {t.min_length or 0} to {t.max_length} characters"
            )
            raise ScenarioError(where, f"{toml_literal(value)} is not allowed here; {rule}{default}", source)
        return
    if isinstance(t, mi.TupleType):
        if not isinstance(value, (list, tuple)):
            raise wrong_type(type_text(t))
        if len(value) != len(t.item_types):
            raise ScenarioError(
                where,
                f"{toml_literal(value)} has {len(value)} entr{'y' if len(value) == 1 else 'ies'}, not {len(t.item_types)}; "
                f"write e.g. {name} = {example}",
                source,
            )
        for k, (item, item_type) in enumerate(zip(value, t.item_types)):
            _locate(item, item_type, (*path, k), None, source)
        return
    if isinstance(t, (mi.ListType, mi.VarTupleType)):
        if not isinstance(value, (list, tuple)):
            raise wrong_type(f"an {type_text(t)}")
        n = len(value)
        if (t.min_length is not None and n < t.min_length) or (t.max_length is not None and n > t.max_length):
            raise ScenarioError(
                where, f"has {n} entries; give {t.min_length or 0} to {t.max_length or 'any number of'}", source
            )
        for k, item in enumerate(value):
            _locate(item, t.item_type, _item_path(path, k, item), None, source)
        return


def _with_hint(t: Any, hint: str) -> Any:
    return mi.Metadata(t, None, {"hint": hint}) if hint and not isinstance(t, mi.Metadata) else t


def _locate_struct(value: Any, t: mi.StructType, path: tuple[Any, ...], source: str) -> None:
    if not isinstance(value, dict):
        raise ScenarioError(
            _dotted(path),
            f"{toml_literal(value)} is {_kind(value)}, not a table; write its fields under [{_dotted(path)}]",
            source,
        )
    fields = {f.encode_name: f for f in t.fields}
    for key in value:
        if key != t.tag_field and key not in fields:
            where = _dotted((*path, key))
            raise ScenarioError(where, f"unknown field {key!r}; valid fields here are: {', '.join(fields)}", source)
    for name, f in fields.items():
        if name not in value:
            if f.required:
                item = _dotted(path) if path else "the file"
                raise ScenarioError(
                    _dotted((*path, name)),
                    f"missing; {item} needs {name} = {_example(f.type)} ({type_text(f.type)})",
                    source,
                )
            continue
        _locate(value[name], f.type, (*path, name), f, source, t.cls)


# ---------------------------------------------------------------- resolution


def _build_shape(f: FormationSpec, rng: np.random.Generator, source: str) -> core_shapes.Shape:
    try:
        if f.shape != "custom":
            if f.positions_m is not None or f.edges is not None or f.distances_m is not None:
                raise ScenarioError(
                    "formation.shape",
                    f"{f.shape!r} is a named shape but positions_m/edges/distances_m are given; "
                    'set shape = "custom" to use them',
                    source,
                )
            if f.shape in ("square", "triangle") and f.robots not in (None, 4 if f.shape == "square" else 3):
                raise ScenarioError(
                    "formation.robots",
                    f"{f.robots} robots do not fit shape {f.shape!r}; "
                    'use shape = "polygon" or "lattice" for other sizes',
                    source,
                )
            return core_shapes.named_shape(f.shape, f.robots, f.side_m)
        if f.edges is None:
            raise ScenarioError("formation.edges", "a custom shape needs edges = [[i, j], ...] (robot ids)", source)
        if f.positions_m is not None:
            n = len(f.positions_m)
        else:
            n = max(max(e) for e in f.edges) if f.edges else 0
        if f.robots is not None and f.robots != n:
            raise ScenarioError(
                "formation.robots", f"{f.robots} does not match the {n} robots of the custom shape", source
            )
        for k, (a, b) in enumerate(f.edges):
            for r in (a, b):
                if not 1 <= r <= n:
                    raise ScenarioError(
                        f"formation.edges[{k}]",
                        f"edge ({a}, {b}): robot {r} is not in the fleet "
                        f"(robots 1-{n}); add it to positions_m or fix the edge",
                        source,
                    )
        edges = np.asarray(f.edges, dtype=np.int64) - 1
        if f.distances_m is not None:
            if len(f.distances_m) != len(f.edges):
                raise ScenarioError(
                    "formation.distances_m",
                    f"{len(f.distances_m)} distances for {len(f.edges)} edges; give one per edge",
                    source,
                )
        if f.positions_m is not None:
            shape = core_shapes.from_coordinates(f.positions_m, edges)
            if f.distances_m is not None and not np.allclose(shape.distances, f.distances_m, atol=1e-6):
                raise ScenarioError(
                    "formation.distances_m", "the distances do not match positions_m; give one or the other", source
                )
            return shape
        if f.distances_m is None:
            raise ScenarioError("formation.positions_m", "a custom shape needs positions_m or distances_m", source)
        pos = core_shapes.realize(edges, f.distances_m, n, rng)
        return core_shapes.from_coordinates(pos, edges)
    except ShapeError as exc:
        raise ScenarioError("formation", str(exc), source) from None


def _assignment(scn: ScenarioFile, shape: core_shapes.Shape, source: str) -> np.ndarray:
    mode = scn.estimators.mode
    m = len(shape.edges)
    if mode == "off":
        return core_assignment.no_estimators(m)
    try:
        if mode == "auto":
            if scn.estimators.assignment:
                raise ScenarioError(
                    "estimators.assignment", 'is given but mode is "auto"; set mode = "explicit" to use it', source
                )
            return core_assignment.auto_assignment(shape.edges, shape.positions)
        est = np.zeros((m, 2), dtype=bool)
        seen = set()
        keys = {frozenset((int(a) + 1, int(b) + 1)): k for k, (a, b) in enumerate(shape.edges)}
        for idx, item in enumerate(scn.estimators.assignment):
            k = keys.get(frozenset(item.edge))
            if k is None:
                raise ScenarioError(
                    f"estimators.assignment[{idx}].edge", f"{list(item.edge)} is not an edge of the formation", source
                )
            if k in seen:
                raise ScenarioError(
                    f"estimators.assignment[{idx}].edge", f"{list(item.edge)} is assigned twice", source
                )
            seen.add(k)
            for r in item.by:
                if r not in item.edge:
                    raise ScenarioError(
                        f"estimators.assignment[{idx}].by",
                        f"robot {r} is not an end of edge {list(item.edge)}; use one or both of its ends",
                        source,
                    )
                est[k, 0 if shape.edges[k][0] + 1 == r else 1] = True
        missing = [k for k in range(m) if k not in seen]
        if missing:
            a, b = shape.edges[missing[0]] + 1
            raise ScenarioError(
                "estimators.assignment", f"edge [{a}, {b}] has no entry; explicit mode needs every edge", source
            )
        core_assignment.validate_assignment(shape.edges, shape.positions, est)
        return est
    except AssignmentError as exc:
        raise ScenarioError("estimators", str(exc), source) from None


def _check_script_limits(scn: ScenarioFile, source: str) -> None:
    """Every script step within ``[limits]`` (the scale followed through the ramps)."""
    lim = scn.limits
    if lim.min_scale > 1.0 or lim.max_scale < 1.0:
        raise ScenarioError(
            "limits",
            f"scale range [{lim.min_scale!r}, {lim.max_scale!r}] must contain 1 "
            "(the shape as given, where every run starts)",
            source,
        )
    scale, target, rate, since = 1.0, 1.0, 0.0, 0.0
    for k, step in enumerate(scn.script):
        at = f"script[{k}]"
        if isinstance(step, TranslateStep):
            speed = math.hypot(step.vx_m_s, step.vy_m_s)
            if speed > lim.max_speed_m_s:
                raise ScenarioError(
                    f"{at}.vx_m_s",
                    f"translation speed {speed:g} m/s is beyond limits.max_speed_m_s = "
                    f"{lim.max_speed_m_s:g}; slow the step down or raise the limit",
                    source,
                )
        elif isinstance(step, RotateStep):
            if abs(step.omega_deg_s) > lim.max_rotation_deg_s:
                raise ScenarioError(
                    f"{at}.omega_deg_s",
                    f"{step.omega_deg_s:g} deg/s is beyond limits.max_rotation_deg_s "
                    f"= {lim.max_rotation_deg_s:g}; turn slower or raise the limit",
                    source,
                )
        elif isinstance(step, ScaleStep):
            if not lim.min_scale <= step.factor <= lim.max_scale:
                raise ScenarioError(
                    f"{at}.factor",
                    f"{step.factor:g} is outside the limits' scale range "
                    f"[{lim.min_scale:g}, {lim.max_scale:g}]; pick a factor inside it",
                    source,
                )
            scale = scale_ramp(scale, target, rate, step.at_s - since)[0]
            new_rate = abs(step.factor - scale) / step.over_s
            if new_rate > lim.max_scale_rate * (1 + 1e-9):
                need = abs(step.factor - scale) / lim.max_scale_rate
                raise ScenarioError(
                    f"{at}.over_s",
                    f"scaling from {scale:g} to {step.factor:g} over {step.over_s:g} s "
                    f"is {new_rate:g}/s, beyond limits.max_scale_rate = {lim.max_scale_rate:g}; "
                    f"set over_s to at least {need:.3g}",
                    source,
                )
            target, rate, since = step.factor, new_rate, step.at_s


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _numpy_scalar(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"{type(obj).__name__} is not a scenario value")


def resolve(scn: ScenarioFile, source: str = "<scenario>") -> Scenario:
    """Fill seeded defaults, build the shape, check everything, and return a :class:`Scenario`."""
    # The declared ranges hold for Structs built in code too: check them on the plain data.
    scn = decode_scenario_data(msgspec.to_builtins(scn, enc_hook=_numpy_scalar), source)
    rng = np.random.default_rng(scn.seed)
    w = scn.world
    if w.lidar.min_range_m >= w.lidar.max_range_m:
        raise ScenarioError(
            "world.lidar.min_range_m",
            f"{w.lidar.min_range_m!r} is not below max_range_m "
            f"({w.lidar.max_range_m!r}); make the LIDAR's range window non-empty",
            source,
        )
    for k in range(1, len(scn.script)):
        if scn.script[k].at_s < scn.script[k - 1].at_s:
            raise ScenarioError(
                f"script[{k}].at_s",
                f"{scn.script[k].at_s} comes before the step above it "
                f"({scn.script[k - 1].at_s}); list script steps in time order",
                source,
            )

    _check_script_limits(scn, source)
    shape = _build_shape(scn.formation, rng, source)
    try:
        core_shapes.check_rigid(shape)
    except ShapeError as exc:
        raise ScenarioError("formation", str(exc), source) from None
    n = shape.n
    est = _assignment(scn, shape, source)

    specs: dict[int, RobotSpec] = {}
    for idx, r in enumerate(scn.robots):
        if not 1 <= r.id <= n:
            raise ScenarioError(
                f"robots[{idx}].id",
                f"robot {r.id} is not in the fleet (robots 1-{n}); remove it or enlarge the formation",
                source,
            )
        if r.id in specs:
            raise ScenarioError(f"robots[{idx}].id", f"robot {r.id} is listed twice; merge the entries", source)
        specs[r.id] = r

    rnd = scn.randomize
    rot0 = _rot(math.radians(w.formation_rotation_deg))
    placed = shape.positions @ rot0.T + np.asarray(w.formation_offset_m)
    period = 1.0 / scn.agent.rate_hz
    # Draw every random default for every robot in a fixed order, whether used or not, so that
    # setting one robot's field does not change the others' draws.
    draws = []
    for i in range(n):
        draws.append(
            dict(
                position=placed[i] + rng.uniform(-rnd.position_spread_m, rnd.position_spread_m, size=2),
                heading=rng.uniform(-math.pi, math.pi),
                bias=rng.uniform(-rnd.range_bias_m, rnd.range_bias_m),
                scale=rng.uniform(-rnd.range_scale_error, rnd.range_scale_error),
                offset=rng.uniform(0, rnd.clock_offset_s),
                skew=rng.uniform(-rnd.clock_skew, rnd.clock_skew),
                jitter=rnd.clock_jitter_s * rng.uniform(0.5, 1.0),
                tick_phase=rng.uniform(0, period),
                sweep_phase=rng.uniform(0, w.lidar.sweep_period_s),
                guess_noise=rng.normal(size=(n, 2)),
            )
        )
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for a, b in shape.edges:
        nbrs[a].append(int(b))
        nbrs[b].append(int(a))
    robots: list[RobotState] = []
    positions = []
    headings = []
    for i in range(n):
        s = specs.get(i + 1, RobotSpec(id=i + 1))
        d = draws[i]
        positions.append(np.asarray(s.position_m if s.position_m is not None else d["position"], dtype=float))
        headings.append(math.radians(s.heading_deg) if s.heading_deg is not None else d["heading"])
    for i in range(n):
        s = specs.get(i + 1, RobotSpec(id=i + 1))
        d = draws[i]
        guess_err = s.guess_error_m if s.guess_error_m is not None else rnd.guess_error_m
        world_to_body = _rot(headings[i]).T
        guess = []
        for j in nbrs[i]:
            rel = world_to_body @ (positions[j] - positions[i]) + guess_err * d["guess_noise"][j]
            guess.append((float(rel[0]), float(rel[1])))
        robots.append(
            RobotState(
                id=i + 1,
                position_m=(float(positions[i][0]), float(positions[i][1])),
                heading_rad=float(headings[i]),
                range_bias_m=float(s.range_bias_m if s.range_bias_m is not None else d["bias"]),
                range_scale_error=float(s.range_scale_error if s.range_scale_error is not None else d["scale"]),
                clock_offset_s=float(s.clock_offset_s if s.clock_offset_s is not None else d["offset"]),
                clock_skew=float(s.clock_skew if s.clock_skew is not None else d["skew"]),
                clock_jitter_s=float(s.clock_jitter_s if s.clock_jitter_s is not None else d["jitter"]),
                tick_phase_s=float(s.tick_phase_s if s.tick_phase_s is not None else d["tick_phase"]),
                sweep_phase_s=float(s.sweep_phase_s if s.sweep_phase_s is not None else d["sweep_phase"]),
                neighbors=[j + 1 for j in nbrs[i]],
                guess_m=guess,
            )
        )
    lim = scn.limits
    longest = float(np.max(shape.distances)) * lim.max_scale
    if longest >= w.lidar.max_range_m:
        raise ScenarioError(
            "limits.max_scale",
            f"{lim.max_scale!r} stretches the longest edge to {longest:.2f} m, "
            f"beyond the LIDAR's range ({w.lidar.max_range_m!r} m); lower it",
            source,
        )
    pos = np.array(positions)
    for i in range(n):
        for j in range(i + 1, n):
            gap = float(np.linalg.norm(pos[i] - pos[j]))
            if gap < 2 * w.body.sensor_radius_m:
                raise ScenarioError(
                    f"robots.{i + 1}.position_m",
                    f"robots {i + 1} and {j + 1} start {gap:.3f} m apart, inside each other; move them apart",
                    source,
                )
    return Scenario(
        fleet=scn.fleet,
        seed=scn.seed,
        duration_s=scn.duration_s,
        sensor=scn.sensor,
        formation=scn.formation,
        gains=scn.gains,
        estimators=scn.estimators,
        agent=scn.agent,
        world=scn.world,
        obstacles=list(scn.obstacles),
        limits=scn.limits,
        script=list(scn.script),
        robots=robots,
        shape_name=shape.name,
        shape_m=[(float(x), float(y)) for x, y in shape.positions],
        edges=[(int(a) + 1, int(b) + 1) for a, b in shape.edges],
        distances_m=[float(d) for d in shape.distances],
        estimates=[(bool(a), bool(b)) for a, b in est],
        source=source,
        recording_epoch_s=float(scn.recording_epoch_s),
        port=scn.port,
    )


def scenario_to_json(scenario: Scenario) -> str:
    return msgspec.json.encode(scenario).decode()


def scenario_from_json(text: str) -> Scenario:
    return msgspec.json.decode(text, type=Scenario)
