"""``[limits]``: how fast the operator may move the shape. Both the scenario file and every robot's
:class:`~phalanx.scenario.agent_config.AgentConfig` hold it."""

from __future__ import annotations

from typing import Annotated

from msgspec import Meta

from phalanx.scenario.base import Spec


class LimitsSpec(Spec, frozen=True):
    """How fast the operator may move the shape: what the LIDAR and perception can follow.

    Measured in the LIDAR sim (tests/sim/test_operator_faults_sim.py): the paper's square holds its shape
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
    max_accel_m_s2: Annotated[
        float,
        Meta(
            gt=0,
            le=100,
            description=(
                "how fast a robot lets its motion parameters (sigma) change: a new command, a stop or a lapse "
                "is ramped at this rate, never taken as a jump"
            ),
            extra={"unit": "m/s^2"},
        ),
    ] = 0.5
    shape_first_error_m: Annotated[
        float,
        Meta(
            gt=0,
            le=1,
            description=(
                "a robot follows the operator's motion (and its scale ramp) in full while every edge it measures "
                "is within this of its length, less and less beyond, not at all from twice it or with a neighbour "
                "lost: the shape comes first"
            ),
        ),
    ] = 0.05
