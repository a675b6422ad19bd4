"""Sweep files: a base scenario, the fields to vary, the seeds.

::

    scenario = "paper_static_calibrated"    # a file (relative to this one) or an example's name
    duration_s = 60                          # simulated seconds per run (default: the scenario's)
    seeds = 3                                # runs per point (or a list of scenario seeds)
    [set]                                    # the same for every run
    sensor = "ideal"
    [[vary]]                                 # grid values
    field = "gains.kappa"
    values = [0.5, 1.0, 2.0]
    [[vary]]                                 # a range: num points from start to stop (log = true: geometric)
    field = "network.scan.delay_s"
    range = { start = 0.0, stop = 1.0, num = 11 }
    [[vary]]                                 # random draws, uniform in [low, high) (log = true: log-uniform)
    field = "randomize.clock_skew"
    random = { low = 0.0, high = 0.1, draws = 8 }
    [[vary]]                                 # fields that vary together
    fields = ["formation.shape", "formation.robots"]
    values = [["lattice", 4], ["lattice", 16]]

The points are the product of the ``[[vary]]`` entries (the first varies slowest); every point
runs once per seed. Seeds are the same at every point (common random numbers: a map's cells
differ by the varied fields only): ``seeds = K`` draws K scenario seeds from the sweep's
``seed``, so run ``r`` is fixed by (sweep, r) and a re-run repeats it exactly.
"""

from __future__ import annotations

import itertools
import tomllib
import typing
from importlib import resources
from pathlib import Path
from typing import Annotated, Any

import msgspec
import numpy as np
from msgspec import Meta

from phalanx.api import overrides_to_sets
from phalanx.errors import InputError, ScenarioError
from phalanx.scenario.examples import find_scenario
from phalanx.scenario.load import load_scenario
from phalanx.scenario.validate import decode_checked, toml_literal


class _Spec(msgspec.Struct, forbid_unknown_fields=True, frozen=True, kw_only=True):
    pass


class RangeSpec(_Spec, frozen=True):
    start: Annotated[float, Meta(description="first value")]
    stop: Annotated[float, Meta(description="last value (included)")]
    num: Annotated[int, Meta(ge=1, le=10000, description="how many values", extra={"hint": "give e.g. num = 10"})]
    log: Annotated[bool, Meta(description="geometric spacing (start and stop above 0)")] = False


class RandomSpec(_Spec, frozen=True):
    low: Annotated[float, Meta(description="lowest value")]
    high: Annotated[float, Meta(description="values are below this")]
    draws: Annotated[int, Meta(ge=1, le=10000, description="how many values", extra={"hint": "give e.g. draws = 10"})]
    log: Annotated[bool, Meta(description="log-uniform (low above 0)")] = False


class VarySpec(_Spec, frozen=True):
    field: Annotated[str, Meta(description="a dotted scenario field, as --set takes it")] | None = None
    fields: Annotated[list[str], Meta(min_length=1, description="fields that vary together")] | None = None
    values: Annotated[list[Any], Meta(min_length=1, description="the values (lists, with fields)")] | None = None
    range: RangeSpec | None = None
    random: RandomSpec | None = None


class SweepFile(_Spec, frozen=True):
    scenario: Annotated[str, Meta(description="a scenario file (relative to the sweep file) or an example's name")]
    duration_s: Annotated[float, Meta(gt=0, description="simulated seconds per run")] | None = None
    seed: Annotated[int, Meta(ge=0, description="the sweep's seed: its random draws and run seeds")] = 1
    seeds: Annotated[int, Meta(ge=1, le=10000)] | Annotated[list[int], Meta(min_length=1)] = 1
    record: Annotated[bool, Meta(description="keep every run's MCAP recording (runs/run-NNNN.mcap)")] = False
    metric: Annotated[str, Meta(description="the metric `phalanx report DIR` maps by default")] = "final_shape_error_m"
    set: dict[str, Any] = {}
    vary: list[VarySpec] = []


class Run(msgspec.Struct, frozen=True, kw_only=True):
    """One run of a sweep: its index, point, scenario seed and the varied fields' values."""

    run: int
    point: int
    seed: int
    values: dict[str, Any]


class Sweep(msgspec.Struct, frozen=True, kw_only=True):
    """A sweep file resolved: the base scenario's text, the fixed overrides, the varied fields
    (table columns), and every run."""

    source: str
    text: str
    scenario_text: str
    scenario_source: str
    duration_s: float | None
    record: bool
    metric: str
    fixed: dict[str, Any]
    fields: list[str]
    runs: list[Run]

    def overrides(self, run: Run) -> dict[str, Any]:
        """The ``--set`` overrides of ``run``: the fixed ones, then its varied values."""
        return {**self.fixed, **run.values}


def _values(v: VarySpec, k: int, seed: int, source: str) -> tuple[list[str], list[tuple[Any, ...]]]:  # noqa: C901 - one branch per way a vary table names its values, each with its own error
    where = f"vary[{k}]"
    if (v.field is None) == (v.fields is None):
        raise ScenarioError(where, 'give either field = "..." or fields = [...]', source)
    given = [x for x in (v.values, v.range, v.random) if x is not None]
    if len(given) != 1:
        raise ScenarioError(where, "give exactly one of values, range or random", source)
    if v.fields is not None:
        if v.values is None:
            raise ScenarioError(
                where, "fields that vary together take values = [[...], ...], one list per point", source
            )
        for i, row in enumerate(v.values):
            if not isinstance(row, list) or len(row) != len(v.fields):
                raise ScenarioError(
                    f"{where}.values[{i}]",
                    f"{toml_literal(row)} must list {len(v.fields)} values, one per field",
                    source,
                )
        return list(v.fields), [tuple(row) for row in v.values]
    name = str(v.field)
    if v.values is not None:
        return [name], [(x,) for x in v.values]
    if v.range is not None:
        r = v.range
        if r.log and not (r.start > 0 and r.stop > 0):
            raise ScenarioError(f"{where}.range", "log = true needs start and stop above 0", source)
        xs = np.geomspace(r.start, r.stop, r.num) if r.log else np.linspace(r.start, r.stop, r.num)
        return [name], [(float(x),) for x in xs]
    d = typing.cast(RandomSpec, v.random)  # the one left of the three
    if not d.high > d.low or (d.log and not d.low > 0):
        raise ScenarioError(f"{where}.random", "needs high above low (and low above 0 with log = true)", source)
    rng = np.random.default_rng([seed, k])
    u = rng.random(d.draws)
    xs = np.exp(np.log(d.low) + u * (np.log(d.high) - np.log(d.low))) if d.log else d.low + u * (d.high - d.low)
    return [name], [(float(x),) for x in xs]


def run_seeds(spec: SweepFile) -> list[int]:
    """The scenario seeds every point runs with: the list given, or ``seeds`` drawn from ``seed``."""
    if isinstance(spec.seeds, list):
        return list(spec.seeds)
    return [int(np.random.SeedSequence([spec.seed, k]).generate_state(1)[0] >> 1) for k in range(spec.seeds)]


def parse_sweep(text: str, source: str = "<sweep>", base_dir: Path | None = None) -> Sweep:  # noqa: C901 - the sweep file's checks in order, each naming its field
    """Decode and expand a sweep file's text; every varied value is checked against the scenario's
    schema (one run with each value alone), so a typo stops the sweep before it starts."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError("(file)", f"not valid TOML: {exc}", source) from None
    spec = decode_checked(data, SweepFile, source)
    ref: str | Path = spec.scenario
    if base_dir is not None and (base_dir / spec.scenario).exists():
        ref = base_dir / spec.scenario
    path = find_scenario(ref)
    try:
        scenario_text = path.read_text()
    except OSError as exc:
        raise ScenarioError("scenario", f"cannot read {path}: {exc.strerror}; check the path", source) from None
    fields: list[str] = []
    groups: list[list[str]] = []
    axes: list[list[tuple[Any, ...]]] = []
    for k, v in enumerate(spec.vary):
        names, column = _values(v, k, spec.seed, source)
        for n in names:
            if n in fields or n in spec.set or n == "seed":
                raise ScenarioError(f"vary[{k}]", f"{n} is set twice (vary, set or seed); set it once", source)
        fields += names
        groups.append(names)
        axes.append(column)
    fixed = dict(spec.set)
    load_scenario(path, overrides_to_sets(fixed))
    for names, column in zip(groups, axes):
        for row in column:
            try:
                load_scenario(path, overrides_to_sets({**fixed, **dict(zip(names, row))}))
            except InputError as exc:
                raise ScenarioError(f"vary {', '.join(names)} = {toml_literal(list(row))}", str(exc), source) from None
    seeds = run_seeds(spec)
    runs: list[Run] = []
    for point, combo in enumerate(itertools.product(*axes)):
        values: dict[str, Any] = {}
        for names, row in zip(groups, combo):
            values.update(zip(names, row))
        for seed in seeds:
            runs.append(Run(run=len(runs), point=point, seed=seed, values=values))
    return Sweep(
        source=source,
        text=text,
        scenario_text=scenario_text,
        scenario_source=str(path),
        duration_s=spec.duration_s,
        record=spec.record,
        metric=spec.metric,
        fixed=fixed,
        fields=fields,
        runs=runs,
    )


def load_sweep(path: str | Path) -> Sweep:
    """Read and expand the sweep file at ``path``: a file, or a packaged sweep's name."""
    p = find_sweep(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError("(file)", f"cannot read it: {exc.strerror}; check the path", str(p)) from None
    return parse_sweep(text, str(p), p.parent)


def sweep_names() -> list[str]:
    """The sweep files shipped in the package (``phalanx/examples/sweeps``), by name."""
    folder = resources.files("phalanx") / "examples" / "sweeps"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


def find_sweep(ref: str | Path) -> Path:
    """A sweep file's path: ``ref`` itself if it is a file, else the packaged sweep of that name."""
    p = Path(ref)
    if p.is_file():
        return p
    stem = p.name.removesuffix(".toml")
    if len(p.parts) == 1 and stem in sweep_names():
        return Path(str(resources.files("phalanx") / "examples" / "sweeps" / f"{stem}.toml"))
    raise InputError(
        f"{ref}: no such sweep file, and no packaged sweep has that name; give a file or one of: {', '.join(sweep_names())}"
    )
