"""Scenario files: TOML decoded into typed Structs, validated, then resolved once.

``load_scenario(path, overrides)`` reads the file, applies ``--set dotted.key=value``
overrides, decodes with unknown fields forbidden, fills seeded random defaults, builds the
desired shape, checks rigidity and the estimator assignment, and returns a frozen
:class:`Scenario`. Every problem raises :class:`phalanx.errors.ScenarioError` naming the field,
the value and the fix.

Units are in the field names (``_m``, ``_s``, ``_deg``, ``_hz``); frames: robot positions are
in the world frame, shape positions in the shape frame (centroid at 0).
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import msgspec
import numpy as np

from phalanx.core import assignment as core_assignment
from phalanx.core import shapes as core_shapes
from phalanx.errors import AssignmentError, ScenarioError, ShapeError

Vec2 = tuple[float, float]


class _Spec(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class FormationSpec(_Spec):
    """The desired shape: a named one, or a custom graph with coordinates or distances."""

    shape: Literal["square", "triangle", "polygon", "lattice", "custom"] = "square"
    robots: int | None = None
    side_m: float = 1.0
    positions_m: list[Vec2] | None = None
    edges: list[tuple[int, int]] | None = None
    distances_m: list[float] | None = None


class GainsSpec(_Spec):
    kappa: float = 1.0
    c: float = 1.0


class EdgeEstimatorSpec(_Spec):
    """``edge = [i, j]`` is estimated ``by = [i]`` (one end) or ``by = [i, j]`` (both ends)."""

    edge: tuple[int, int]
    by: list[int]


class EstimatorSpec(_Spec):
    mode: Literal["auto", "explicit", "off"] = "auto"
    assignment: list[EdgeEstimatorSpec] = []


class RandomizeSpec(_Spec):
    """Spreads of the seeded random defaults for robot fields left out of ``[[robots]]``."""

    position_spread_m: float = 0.05
    range_bias_m: float = 0.005
    range_scale_error: float = 0.002
    clock_offset_s: float = 36000.0
    clock_skew: float = 0.03
    clock_jitter_s: float = 0.01
    guess_error_m: float = 0.1


class RobotSpec(_Spec):
    """One robot's ground truth and private parameters; any field left out is drawn from the seed."""

    id: int
    position_m: Vec2 | None = None
    heading_deg: float | None = None
    range_bias_m: float | None = None
    range_scale_error: float | None = None
    clock_offset_s: float | None = None
    clock_skew: float | None = None
    clock_jitter_s: float | None = None
    tick_phase_s: float | None = None
    sweep_phase_s: float | None = None
    guess_error_m: float | None = None


class AgentSpec(_Spec):
    """What every robot's software is set to.

    ``profile`` picks the defaults of the fields below it: ``"phalanx"`` (robust perception,
    friction compensation at the platform's breakaway speed) or ``"paper"`` (the paper's robots
    as built: ranges taken as the scanner gives them, spikes included, and plain velocity
    commands). A field given explicitly wins over its profile's default.
    """

    rate_hz: float = 5.0
    lost_timeout_s: float = 2.0
    gate_m: float = 0.3
    profile: Annotated[Literal["phalanx", "paper"], msgspec.Meta(
        description="robot software profile: phalanx (robust perception, friction compensation) or paper "
                    "(the paper's robots: raw ranges with spikes, no compensation)")] = "phalanx"
    perception: Annotated[Literal["robust", "paper"] | None, msgspec.Meta(
        description="how ranges are taken from a scan: robust (despike, circle fit, glitch check) or paper "
                    "(nearest return in the neighbour's gate plus the housing radius); default from profile")] = None
    friction_compensation_m_s: Annotated[Annotated[float, msgspec.Meta(ge=0)] | None, msgspec.Meta(
        description="[m/s] breakaway speed the robot's sigma-delta friction compensator pulses at (0: off); default "
                    "from profile: the platform's own breakaway speed (world.friction_deadzone_m_s) or 0 for paper")] = None


class LidarSpec(_Spec):
    beams: int = 360
    sweep_period_s: float = 0.2
    max_range_m: float = 6.0
    min_range_m: float = 0.15
    noise_fraction: float = 0.002
    noise_floor_m: float = 0.0005
    outlier_probability: float = 0.02


class BodySpec(_Spec):
    """Robot geometry: the LIDAR housing (what neighbours range to) and the chassis below it."""

    sensor_radius_m: float = 0.035
    chassis_length_m: float = 0.45
    chassis_width_m: float = 0.35
    chassis_offset_m: float = 0.15


class WorldSpec(_Spec):
    physics_rate_hz: float = 100.0
    max_speed_m_s: float = 1.0
    friction_deadzone_m_s: float = 0.015
    command_timeout_s: float = 0.6
    truth_rate_hz: float = 20.0
    formation_offset_m: Vec2 = (0.0, 0.0)
    formation_rotation_deg: float = 0.0
    lidar: LidarSpec = LidarSpec()
    body: BodySpec = BodySpec()


class CircleObstacle(_Spec, tag="circle", tag_field="type"):
    center_m: Vec2
    radius_m: float


class RectangleObstacle(_Spec, tag="rectangle", tag_field="type"):
    center_m: Vec2
    size_m: Vec2
    angle_deg: float = 0.0


class WallObstacle(_Spec, tag="wall", tag_field="type"):
    start_m: Vec2
    end_m: Vec2


Obstacle = Union[CircleObstacle, RectangleObstacle, WallObstacle]


class TranslateStep(_Spec, tag="translate", tag_field="action"):
    """From ``at_s`` on, translate the shape at (vx, vy) [m/s; shape frame]."""

    at_s: float
    vx_m_s: float
    vy_m_s: float


class RotateStep(_Spec, tag="rotate", tag_field="action"):
    """From ``at_s`` on, rotate the shape about its centroid at ``omega_deg_s`` [deg/s]."""

    at_s: float
    omega_deg_s: float


class ScaleStep(_Spec, tag="scale", tag_field="action"):
    """From ``at_s``, ramp the scale factor to ``factor`` over ``over_s`` seconds."""

    at_s: float
    factor: float
    over_s: float = 5.0


class StopStep(_Spec, tag="stop", tag_field="action"):
    """At ``at_s``, stop translating and rotating (the scale stays)."""

    at_s: float


ScriptStep = Union[TranslateStep, RotateStep, ScaleStep, StopStep]


class ScenarioFile(_Spec):
    """A scenario file as written."""

    fleet: str = "paper"
    seed: int = 1
    duration_s: float = 60.0
    sensor: Literal["lidar", "ideal"] = "lidar"
    formation: FormationSpec = FormationSpec()
    gains: GainsSpec = GainsSpec()
    estimators: EstimatorSpec = EstimatorSpec()
    randomize: RandomizeSpec = RandomizeSpec()
    agent: AgentSpec = AgentSpec()
    world: WorldSpec = WorldSpec()
    robots: list[RobotSpec] = []
    obstacles: list[Obstacle] = []
    script: list[ScriptStep] = []


class RobotState(_Spec):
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


class Scenario(_Spec):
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


class AgentConfig(_Spec):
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
    perception: Literal["robust", "paper"] = "robust"


def agent_software(scenario: Scenario) -> tuple[str, float]:
    """``(perception mode, friction compensation breakaway speed [m/s])`` of the scenario's robots.

    Explicit ``agent`` fields win; otherwise the profile decides: ``"phalanx"`` compensates at
    the platform's own breakaway speed (``world.friction_deadzone_m_s``: a robot knows its base,
    and a base without friction gets no compensation), ``"paper"`` sends plain commands.
    """
    a = scenario.agent
    perception = a.perception or ("paper" if a.profile == "paper" else "robust")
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
        friction_compensation_m_s=agent_software(scenario)[1],
        perception=agent_software(scenario)[0],
        sensor=scenario.sensor,
        sensor_radius_m=scenario.world.body.sensor_radius_m,
        max_range_m=scenario.world.lidar.max_range_m,
        seed=scenario.seed * 1000 + robot,
    )


# ---------------------------------------------------------------- loading and overrides

_ERR_PATH = re.compile(r"- at `\$(?P<path>[^`]*)`")


def _dotted(path: str) -> str:
    """msgspec's ``$.a.b[0].c`` as ``a.b[0].c``."""
    return path.lstrip(".") or "(top level)"


def _apply_override(data: dict, assignment: str, source: str) -> None:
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
                raise ScenarioError(key, f"robot {part!r} is not a robot id; write e.g. robots.2.range_bias_m=0.004", source)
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


def _check_finite(obj: Any, path: str, source: str) -> None:
    if isinstance(obj, float):
        if not math.isfinite(obj):
            raise ScenarioError(path, f"{obj!r} is not a finite number; give a real value", source)
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{path}.{k}" if path else str(k), source)
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{path}[{i}]", source)


def parse_scenario_file(text: str, source: str = "<scenario>", overrides: list[str] = ()) -> ScenarioFile:
    """Decode TOML text (plus overrides) into a :class:`ScenarioFile`, or raise ``ScenarioError``."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("(file)", f"not valid TOML: {exc}", source) from None
    for item in overrides:
        _apply_override(data, item, source)
    _check_finite(data, "", source)
    try:
        return msgspec.convert(data, ScenarioFile)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        m = _ERR_PATH.search(msg)
        field = _dotted(m.group("path")) if m else "(file)"
        detail = _ERR_PATH.sub("", msg).strip()
        unknown = re.match(r"Object contains unknown field `(?P<f>[^`]+)`", detail)
        if unknown:
            fname = unknown.group("f")
            section = _section_type(field)
            valid = ", ".join(section.__struct_fields__) if section else "see docs/SCENARIOS.md"
            where = f"{field}.{fname}" if m else fname
            raise ScenarioError(where, f"unknown field {fname!r}; valid fields here are: {valid}", source) from None
        value = _value_at(data, field)
        choices = _choices(field)
        if choices:
            raise ScenarioError(field, f"{value!r} is not one of: {', '.join(choices)}", source) from None
        shown = "" if value is _MISSING else f"{value!r}: "
        raise ScenarioError(field, f"{shown}{detail}; see docs/SCENARIOS.md for this field", source) from None


_MISSING = object()


def _value_at(data: Any, field: str) -> Any:
    node = data
    for part in re.findall(r"[^.\[\]]+", field):
        try:
            node = node[int(part)] if isinstance(node, list) else node[part]
        except (KeyError, IndexError, ValueError, TypeError):
            return _MISSING
    return node


def _choices(field: str) -> list[str]:
    """The allowed values of a Literal field, if ``field`` is one."""
    if "." in field:
        parent, name = field.rsplit(".", 1)
    else:
        parent, name = "(top level)", field
    section = _section_type(parent)
    if section is None or name not in section.__struct_fields__:
        return []
    ftype = dict(zip(section.__struct_fields__, (f.type for f in msgspec.structs.fields(section))))[name]
    if getattr(ftype, "__origin__", None) is Literal:
        return [str(a) for a in ftype.__args__]
    return []


def _section_type(field: str):
    node: Any = ScenarioFile
    if field == "(top level)":
        return node
    for part in re.sub(r"\[\d+\]", "", field).split("."):
        hints = {f: t for f, t in zip(node.__struct_fields__, msgspec.structs.fields(node))}
        info = hints.get(part)
        if info is None:
            return None
        t = info.type
        for cand in (t, *getattr(t, "__args__", ())):
            if isinstance(cand, type) and issubclass(cand, msgspec.Struct):
                node = cand
                break
            for inner in getattr(cand, "__args__", ()):
                if isinstance(inner, type) and issubclass(inner, msgspec.Struct):
                    node = inner
                    break
        else:
            return None
    return node


def load_scenario(path: str | Path, overrides: list[str] = ()) -> Scenario:
    """Read, override, validate and resolve a scenario file."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError("(file)", f"cannot read {p}: {exc.strerror}; check the path", str(p)) from None
    return resolve(parse_scenario_file(text, str(p), overrides), source=str(p))


def default_scenario_path() -> Path:
    """The paper's calibrated static square, shipped in ``examples/`` (or next to the package)."""
    here = Path(__file__).resolve().parent
    for cand in (here.parent / "examples" / "paper_static_calibrated.toml", here / "examples" / "paper_static_calibrated.toml"):
        if cand.exists():
            return cand
    raise ScenarioError("(file)", "the default scenario file is missing; pass a scenario path")


# ---------------------------------------------------------------- resolution


def _positive(value: float, field: str, source: str, allow_zero: bool = False) -> None:
    if value < 0 or (value == 0 and not allow_zero):
        need = "zero or more" if allow_zero else "greater than zero"
        raise ScenarioError(field, f"{value!r} must be {need}", source)


def _build_shape(f: FormationSpec, rng: np.random.Generator, source: str) -> core_shapes.Shape:
    _positive(f.side_m, "formation.side_m", source)
    try:
        if f.shape != "custom":
            if f.positions_m is not None or f.edges is not None or f.distances_m is not None:
                raise ScenarioError(
                    "formation.shape", f"{f.shape!r} is a named shape but positions_m/edges/distances_m are given; "
                    "set shape = \"custom\" to use them", source)
            if f.shape in ("square", "triangle") and f.robots not in (None, 4 if f.shape == "square" else 3):
                raise ScenarioError("formation.robots", f"{f.robots} robots do not fit shape {f.shape!r}; "
                                    "use shape = \"polygon\" or \"lattice\" for other sizes", source)
            if f.robots is not None and f.robots < 2:
                raise ScenarioError("formation.robots", f"{f.robots} is too few; a formation needs at least 2 robots", source)
            return core_shapes.named_shape(f.shape, f.robots, f.side_m)
        if f.edges is None:
            raise ScenarioError("formation.edges", "a custom shape needs edges = [[i, j], ...] (robot ids)", source)
        if f.positions_m is not None:
            n = len(f.positions_m)
        else:
            n = max(max(e) for e in f.edges) if f.edges else 0
        if f.robots is not None and f.robots != n:
            raise ScenarioError("formation.robots", f"{f.robots} does not match the {n} robots of the custom shape", source)
        for k, (a, b) in enumerate(f.edges):
            for r in (a, b):
                if not 1 <= r <= n:
                    raise ScenarioError(f"formation.edges[{k}]", f"edge ({a}, {b}): robot {r} is not in the fleet "
                                        f"(robots 1-{n}); add it to positions_m or fix the edge", source)
        edges = np.asarray(f.edges, dtype=np.int64) - 1
        if f.distances_m is not None:
            if len(f.distances_m) != len(f.edges):
                raise ScenarioError("formation.distances_m", f"{len(f.distances_m)} distances for {len(f.edges)} edges; "
                                    "give one per edge", source)
            for k, d in enumerate(f.distances_m):
                if d <= 0:
                    raise ScenarioError(f"formation.distances_m[{k}]", f"{d!r} for edge {tuple(f.edges[k])} must be a "
                                        "positive distance in metres", source)
        if f.positions_m is not None:
            shape = core_shapes.from_coordinates(f.positions_m, edges)
            if f.distances_m is not None and not np.allclose(shape.distances, f.distances_m, atol=1e-6):
                raise ScenarioError("formation.distances_m", "the distances do not match positions_m; give one or the other", source)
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
                raise ScenarioError("estimators.assignment", "is given but mode is \"auto\"; set mode = \"explicit\" to use it", source)
            return core_assignment.auto_assignment(shape.edges, shape.positions)
        est = np.zeros((m, 2), dtype=bool)
        seen = set()
        keys = {frozenset((int(a) + 1, int(b) + 1)): k for k, (a, b) in enumerate(shape.edges)}
        for idx, item in enumerate(scn.estimators.assignment):
            k = keys.get(frozenset(item.edge))
            if k is None:
                raise ScenarioError(f"estimators.assignment[{idx}].edge", f"{list(item.edge)} is not an edge of the formation", source)
            if k in seen:
                raise ScenarioError(f"estimators.assignment[{idx}].edge", f"{list(item.edge)} is assigned twice", source)
            seen.add(k)
            for r in item.by:
                if r not in item.edge:
                    raise ScenarioError(f"estimators.assignment[{idx}].by", f"robot {r} is not an end of edge "
                                        f"{list(item.edge)}; use one or both of its ends", source)
                est[k, 0 if shape.edges[k][0] + 1 == r else 1] = True
        missing = [k for k in range(m) if k not in seen]
        if missing:
            a, b = shape.edges[missing[0]] + 1
            raise ScenarioError("estimators.assignment", f"edge [{a}, {b}] has no entry; explicit mode needs every edge", source)
        core_assignment.validate_assignment(shape.edges, shape.positions, est)
        return est
    except AssignmentError as exc:
        raise ScenarioError("estimators", str(exc), source) from None


def _rot(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def resolve(scn: ScenarioFile, source: str = "<scenario>") -> Scenario:
    """Fill seeded defaults, build the shape, check everything, and return a :class:`Scenario`."""
    rng = np.random.default_rng(scn.seed)
    for name in ("duration_s",):
        _positive(getattr(scn, name), name, source)
    _positive(scn.gains.kappa, "gains.kappa", source)
    _positive(scn.gains.c, "gains.c", source)
    _positive(scn.agent.rate_hz, "agent.rate_hz", source)
    _positive(scn.agent.lost_timeout_s, "agent.lost_timeout_s", source)
    _positive(scn.agent.gate_m, "agent.gate_m", source)
    w = scn.world
    for name in ("physics_rate_hz", "max_speed_m_s", "command_timeout_s", "truth_rate_hz"):
        _positive(getattr(w, name), f"world.{name}", source)
    _positive(w.friction_deadzone_m_s, "world.friction_deadzone_m_s", source, allow_zero=True)
    lid = w.lidar
    if lid.beams < 8:
        raise ScenarioError("world.lidar.beams", f"{lid.beams} beams is too few; use at least 8 (the paper's LIDAR has 360)", source)
    for name in ("sweep_period_s", "max_range_m"):
        _positive(getattr(lid, name), f"world.lidar.{name}", source)
    for name in ("min_range_m", "noise_fraction", "noise_floor_m"):
        _positive(getattr(lid, name), f"world.lidar.{name}", source, allow_zero=True)
    if not 0 <= lid.outlier_probability <= 1:
        raise ScenarioError("world.lidar.outlier_probability", f"{lid.outlier_probability!r} must be between 0 and 1", source)
    for name in ("sensor_radius_m", "chassis_length_m", "chassis_width_m"):
        _positive(getattr(w.body, name), f"world.body.{name}", source)
    for k, ob in enumerate(scn.obstacles):
        if isinstance(ob, CircleObstacle):
            _positive(ob.radius_m, f"obstacles[{k}].radius_m", source)
        elif isinstance(ob, RectangleObstacle):
            _positive(min(ob.size_m), f"obstacles[{k}].size_m", source)
    for k, step in enumerate(scn.script):
        _positive(step.at_s, f"script[{k}].at_s", source, allow_zero=True)
        if isinstance(step, ScaleStep):
            _positive(step.factor, f"script[{k}].factor", source)
            _positive(step.over_s, f"script[{k}].over_s", source)
    for k in range(1, len(scn.script)):
        if scn.script[k].at_s < scn.script[k - 1].at_s:
            raise ScenarioError(f"script[{k}].at_s", f"{scn.script[k].at_s} comes before the step above it "
                                f"({scn.script[k - 1].at_s}); list script steps in time order", source)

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
            raise ScenarioError(f"robots[{idx}].id", f"robot {r.id} is not in the fleet (robots 1-{n}); "
                                "remove it or enlarge the formation", source)
        if r.id in specs:
            raise ScenarioError(f"robots[{idx}].id", f"robot {r.id} is listed twice; merge the entries", source)
        if r.clock_skew is not None and r.clock_skew <= -0.5:
            raise ScenarioError(f"robots[{idx}].clock_skew", f"{r.clock_skew!r} would stop the clock; use a few percent", source)
        for name in ("clock_jitter_s", "guess_error_m"):
            v = getattr(r, name)
            if v is not None:
                _positive(v, f"robots[{idx}].{name}", source, allow_zero=True)
        specs[r.id] = r

    rnd = scn.randomize
    rot0 = _rot(math.radians(w.formation_rotation_deg))
    placed = shape.positions @ rot0.T + np.asarray(w.formation_offset_m)
    period = 1.0 / scn.agent.rate_hz
    # Draw every random default for every robot in a fixed order, whether used or not, so that
    # setting one robot's field does not change the others' draws.
    draws = []
    for i in range(n):
        draws.append(dict(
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
        ))
    nbrs = [[] for _ in range(n)]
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
        robots.append(RobotState(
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
        ))
    pos = np.array(positions)
    for i in range(n):
        for j in range(i + 1, n):
            gap = float(np.linalg.norm(pos[i] - pos[j]))
            if gap < 2 * w.body.sensor_radius_m:
                raise ScenarioError(f"robots.{i + 1}.position_m", f"robots {i + 1} and {j + 1} start {gap:.3f} m apart, "
                                    "inside each other; move them apart", source)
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
        script=list(scn.script),
        robots=robots,
        shape_name=shape.name,
        shape_m=[(float(x), float(y)) for x, y in shape.positions],
        edges=[(int(a) + 1, int(b) + 1) for a, b in shape.edges],
        distances_m=[float(d) for d in shape.distances],
        estimates=[(bool(a), bool(b)) for a, b in est],
        source=source,
    )


def with_overrides(base: ScenarioFile, **fields) -> ScenarioFile:
    """A copy of a scenario file with top-level fields replaced (for programmatic use)."""
    return msgspec.structs.replace(base, **fields)


def scenario_to_json(scenario: Scenario) -> str:
    return msgspec.json.encode(scenario).decode()


def scenario_from_json(text: str) -> Scenario:
    return msgspec.json.decode(text, type=Scenario)
