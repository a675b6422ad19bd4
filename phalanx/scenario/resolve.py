"""A :class:`~phalanx.scenario.schema.ScenarioFile` resolved once into a
:class:`~phalanx.scenario.schema.Scenario`: seeded random defaults, the desired shape, rigidity,
the estimator assignment, the script against ``[limits]``."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import numpy as np

from phalanx.core import assignment as core_assignment
from phalanx.core import shapes as core_shapes
from phalanx.core.limits import Limits, MotionValues
from phalanx.core.motion import scale_ramp
from phalanx.errors import AssignmentError, ScenarioError, ShapeError
from phalanx.scenario.network import NetworkSpec
from phalanx.scenario.schema import (
    PI_BASE_MIN_RATE_HZ,
    FormationSpec,
    RobotSpec,
    RobotState,
    RotateStep,
    ScaleStep,
    Scenario,
    ScenarioFile,
    TranslateStep,
)
from phalanx.scenario.validate import decode_scenario_data


def _build_shape(f: FormationSpec, rng: np.random.Generator, source: str) -> core_shapes.Shape:  # noqa: C901 - one branch per shape kind and its field checks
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


def _assignment(scn: ScenarioFile, shape: core_shapes.Shape, source: str) -> np.ndarray:  # noqa: C901 - one branch per estimator mode and its checks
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
    limits = Limits.of(lim)
    field = {"speed": "vx_m_s", "rotation": "omega_deg_s", "scale": "factor", "scale_rate": "over_s"}
    scale, target, rate, since = 1.0, 1.0, 0.0, 0.0
    for k, step in enumerate(scn.script):
        if isinstance(step, TranslateStep):
            motion = MotionValues(step.vx_m_s, step.vy_m_s, 0.0, scale, scale, 0.0)
        elif isinstance(step, RotateStep):
            motion = MotionValues(0.0, 0.0, math.radians(step.omega_deg_s), scale, scale, 0.0)
        elif isinstance(step, ScaleStep):
            scale = scale_ramp(scale, target, rate, step.at_s - since)[0]
            motion = MotionValues(0.0, 0.0, 0.0, scale, step.factor, (step.factor - scale) / step.over_s)
            target, rate, since = step.factor, abs(motion.scale_rate), step.at_s
        else:
            continue
        found = limits.excesses(motion)
        if found:
            raise ScenarioError(f"script[{k}].{field[found[0].quantity]}", found[0].explain("raise the limit"), source)


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def _numpy_scalar(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"{type(obj).__name__} is not a scenario value")


def resolve(scn: ScenarioFile, source: str = "<scenario>") -> Scenario:  # noqa: C901 - the resolution steps in their documented order, each raising its own field's error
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
    if w.base == "pi" and w.physics_rate_hz < PI_BASE_MIN_RATE_HZ:
        raise ScenarioError(
            "world.physics_rate_hz",
            f"{w.physics_rate_hz:g} is too slow for world.base = 'pi': its wheel-speed loop runs on the physics "
            f"ticks; set world.physics_rate_hz to at least {PI_BASE_MIN_RATE_HZ:g}",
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
    if rnd.rate_spread_hz >= scn.agent.rate_hz:
        raise ScenarioError(
            "randomize.rate_spread_hz",
            f"{rnd.rate_spread_hz:g} would draw control rates down to {scn.agent.rate_hz - rnd.rate_spread_hz:g} Hz "
            f"(agent.rate_hz {scn.agent.rate_hz:g} +- {rnd.rate_spread_hz:g}); keep it below agent.rate_hz",
            source,
        )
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
    # The rate spread is drawn last, after every other draw, so that scenarios without it draw
    # exactly what they drew before the field existed.
    rate_draws = rng.uniform(-1.0, 1.0, size=n)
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
        rate = s.rate_hz if s.rate_hz is not None else scn.agent.rate_hz + rnd.rate_spread_hz * rate_draws[i]
        # Its first tick falls within its own period: the phase drawn for the fleet's, scaled.
        tick_phase = d["tick_phase"] * (scn.agent.rate_hz / rate)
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
                rate_hz=float(rate),
                tick_phase_s=float(s.tick_phase_s if s.tick_phase_s is not None else tick_phase),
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
        network=_seeded_network(scn),
    )


def _seeded_network(scn: ScenarioFile) -> NetworkSpec | None:
    """The ``[network]`` section with its seed filled in (the scenario's, unless it names one)."""
    if scn.network is None or scn.network.seed is not None:
        return scn.network
    return msgspec.structs.replace(scn.network, seed=scn.seed)
