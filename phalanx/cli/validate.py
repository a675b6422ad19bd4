"""``phalanx validate``: a scenario checked and what it resolves to; ``--plan`` the fleet's
processes; ``--fields`` every scenario field."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Optional

import typer

from phalanx.cli.options import JsonOpt, Range, ScenarioArg, SetOpt, fail, load
from phalanx.errors import InputError
from phalanx.scenario.examples import find_scenario
from phalanx.scenario.load import load_scenario


def validate(
    scenario: ScenarioArg = None,
    set_: SetOpt = None,
    json_: JsonOpt = False,
    plan: Annotated[
        bool,
        typer.Option(
            "--plan",
            help="Print the fleet plan instead: every process of a run, its user, command line, credentials, config, dependencies, restart policy and health check (--json: as one object).",
        ),
    ] = False,
    target: Annotated[
        str,
        typer.Option(help="With --plan: local (what `phalanx up` starts) or compose (what `phalanx compose` renders)."),
    ] = "local",
    agents: Annotated[
        Optional[int], typer.Option(help="With --plan: number of agents (more than 4: a rigid lattice)."), Range(ge=2)
    ] = None,
    fields: Annotated[
        bool,
        typer.Option("--fields", help="Print every scenario field with its type, default, range and unit, and exit."),
    ] = False,
    check_doc: Annotated[
        Optional[Path],
        typer.Option(hidden=True, help="With --fields: exit 1 if this file's field tables differ from the schema."),
    ] = None,
    write_doc: Annotated[
        Optional[Path],
        typer.Option(hidden=True, help="With --fields: rewrite this file's field tables from the schema."),
    ] = None,
) -> None:
    """Check a scenario file and print what it resolves to (shape, estimator assignment, robots).

    Every field with its type, default, range and unit: `phalanx validate --fields`.
    """
    if fields:
        _field_reference(check_doc, write_doc)
        return
    if plan:
        _print_plan(scenario, list(set_ or []), target, agents, json_)
        return
    try:
        scn = load(scenario, set_)
    except InputError as exc:
        fail(str(exc), as_json=json_)
    edges: list[dict[str, Any]] = []
    for (a, b), d, (ta, tb) in zip(scn.edges, scn.distances_m, scn.estimates):
        edges.append({"edge": [a, b], "distance_m": d, "estimated_by": [r for r, flag in ((a, ta), (b, tb)) if flag]})
    if json_:
        typer.echo(
            json.dumps(
                {
                    "source": scn.source,
                    "ok": True,
                    "fleet": scn.fleet,
                    "shape": scn.shape_name,
                    "robots": scn.n,
                    "sensor": scn.sensor,
                    "edges": edges,
                }
            )
        )
        return
    typer.echo(
        f"{scn.source}: ok: fleet={scn.fleet} shape={scn.shape_name} robots={scn.n} edges={len(scn.edges)} sensor={scn.sensor}"
    )
    for e in edges:
        by = e["estimated_by"]
        who = "nobody" if not by else (" and ".join(f"robot {r}" for r in by))
        typer.echo(f"  edge {e['edge'][0]}-{e['edge'][1]}: d = {e['distance_m']:.3f} m, estimated by {who}")


def _print_plan(scenario: Path | None, overrides: list[str], target: str, agents: int | None, as_json: bool) -> None:
    from phalanx.runtime import plan as fleet_plan  # start-up: only for validate --plan
    from phalanx.runtime.compose import compose_plan  # start-up: only for validate --plan
    from phalanx.runtime.launcher import fleet_overrides  # start-up: only for validate --plan

    try:
        if target == "compose":
            p = compose_plan(scenario, overrides, agents)[0]
        elif target == "local":
            path = find_scenario(scenario)
            sets = fleet_overrides(path, overrides, agents)
            p = fleet_plan.build_plan(
                load_scenario(path, sets), str(path.resolve()), sets, target="local", run_dir="<run dir>"
            )
        else:
            fail(f"--target {target!r}: choose local or compose")
    except InputError as exc:
        fail(str(exc))
    typer.echo(fleet_plan.plan_to_json(p) if as_json else fleet_plan.plan_text(p))


def _field_reference(check: Path | None, write: Path | None) -> None:
    from phalanx.scenario import doc as scenario_doc  # start-up: only for the field reference

    target = write if write is not None else check
    if target is None:
        typer.echo(scenario_doc.render_all(), nl=False)
        return
    problem = scenario_doc.check_or_write(target, write is not None)
    if problem:
        typer.echo(problem, err=True)
        raise typer.Exit(code=1)
