"""The ``phalanx`` command line: the one entry point of every process, thin shells over the library.

``phalanx <verb>`` (or ``python -m phalanx <verb>``) runs the science (``sim``, ``report``,
``validate``) and every process of a distributed run (``router``, ``world``, ``agent``,
``record``, ``operator``, ``up``). Library code raises :class:`phalanx.errors.InputError` with
a message that names the field and the fix; only the command line turns it into exit status 2.
Results go to stdout; log lines go to stderr, set up once here (``-q``, ``-v``, ``--log-level``).
"""

from __future__ import annotations

import json
import logging
import os
import sys
from importlib.metadata import version as package_version
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Optional

import typer

from phalanx import LOG_FORMAT
from phalanx.errors import InputError
from phalanx.runtime.commands import register as register_runtime
from phalanx.scenario.examples import DEFAULT_EXAMPLE, copy_examples, example_names, example_summary, find_scenario
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario

if TYPE_CHECKING:
    from phalanx.recording import Recording

log = logging.getLogger("phalanx")

LOG_LEVELS = ("debug", "info", "warning", "error")

app = typer.Typer(
    name="phalanx",
    help="Fully distributed multi-robot formation control with online sensor self-calibration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def setup_logging(level: str = "info") -> None:
    """Stable one-line log records on stderr, once per process; Zenoh's own at WARNING."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT, stream=sys.stderr, force=True)
    logging.getLogger("zenoh").setLevel(logging.WARNING)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"phalanx {package_version('phalanx')}")
        raise typer.Exit()


@app.callback()
def _global_options(
    quiet: Annotated[bool, typer.Option("-q", "--quiet", help="Log warnings and errors only.")] = False,
    verbose: Annotated[bool, typer.Option("-v", "--verbose", help="Log debug lines too.")] = False,
    log_level: Annotated[
        Optional[str],
        typer.Option("--log-level", help=f"Log level: {', '.join(LOG_LEVELS)} (default info; overrides -q and -v)."),
    ] = None,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    level = "warning" if quiet else "debug" if verbose else "info"
    if log_level is not None:
        if log_level.lower() not in LOG_LEVELS:
            fail(f"--log-level {log_level!r}: choose one of {', '.join(LOG_LEVELS)}")
        level = log_level.lower()
    setup_logging(level)


ScenarioArg = Annotated[
    Optional[Path],
    typer.Argument(
        help="Scenario TOML file, or the name of a packaged example (`phalanx examples` lists them; "
        "default: paper_static_calibrated, the paper's calibrated static square)."
    ),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option(
        "--set", help="Override any scenario field: --set gains.c=0.5 --set robots.2.range_bias_m=0.004 (repeatable)."
    ),
]


def fail(message: str) -> None:
    """Print an input error and exit with status 2 (no traceback)."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def load(scenario: Path | None, overrides: list[str] | None, **extra: str) -> Scenario:
    sets = list(overrides or []) + [f"{k}={v}" for k, v in extra.items()]
    return load_scenario(scenario, sets)


JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of the text summary.")]


@app.command()
def sim(
    scenario: ScenarioArg = None,
    duration: Annotated[
        Optional[float], typer.Option(help="Simulated seconds to run (default: the scenario's duration_s).")
    ] = None,
    seed: Annotated[
        Optional[int],
        typer.Option(help="Random seed; the same seed gives the same recording (default: the scenario's)."),
    ] = None,
    out: Annotated[
        Optional[Path], typer.Option(help="MCAP recording to write (default: runs/<scenario>/run.mcap).")
    ] = None,
    sensor: Annotated[
        Optional[str],
        typer.Option(
            help="lidar (ray-cast scans, perception) or ideal (neighbours' range and bearing handed over, fast)."
        ),
    ] = None,
    figures: Annotated[bool, typer.Option(help="Also write the report's figures next to the recording.")] = True,
    scans: Annotated[bool, typer.Option(help="Record every LIDAR scan too (large files).")] = False,
    set_: SetOpt = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar (on a terminal).")] = True,
    json_: JsonOpt = False,
) -> None:
    """Run a scenario lock-stepped on simulated time in one process, record it, and report."""
    from rich.progress import Progress  # start-up: only the simulator's progress bar

    from phalanx.sim.lockstep import run_lockstep  # start-up: agent processes never load the simulator

    extra = {}
    if seed is not None:
        extra["seed"] = str(seed)
    if sensor is not None:
        if sensor not in ("lidar", "ideal"):
            fail(f"--sensor {sensor!r}: choose lidar or ideal")
        extra["sensor"] = f'"{sensor}"'
    try:
        scn = load(scenario, set_, **extra)
    except InputError as exc:
        fail(str(exc))
    stem = Path(scn.source).stem if scn.source else "run"
    out_path = out if out is not None else Path("runs") / stem / "run.mcap"
    out_path.parent.mkdir(parents=True, exist_ok=True)
    total = float(duration if duration is not None else scn.duration_s)
    if total <= 0:
        fail(f"--duration {total!r} must be greater than zero")
    log.info(
        "sim scenario=%s fleet=%s robots=%d sensor=%s seed=%d duration=%gs",
        scn.source,
        scn.fleet,
        scn.n,
        scn.sensor,
        scn.seed,
        total,
    )
    beside = (os.cpu_count() or 1) > 1  # the recording in its own process, beside the loops
    if progress and sys.stderr.isatty():
        with Progress(transient=True) as bar:
            task = bar.add_task("simulating", total=total)
            result = run_lockstep(
                scn,
                total,
                out_path,
                include_scans=scans,
                progress=lambda t, d: bar.update(task, completed=t),
                recorder_process=beside,
            )
    else:
        result = run_lockstep(scn, total, out_path, include_scans=scans, recorder_process=beside)
    log.info(
        "sim recorded %s ticks=%d scans=%d dropped=%d",
        out_path,
        sum(result.ticks.values()),
        result.scans,
        result.dropped,
    )
    _report_and_figures(
        out_path,
        out_path.parent / "figures" if figures else None,
        as_json=json_,
        write_json=out_path.with_suffix(".report.json"),
        recorded=result.recorded,
    )


def _report_and_figures(
    recording: Path,
    figures_dir: Path | None,
    as_json: bool,
    write_json: Path | None = None,
    fig_format: str = "png",
    dpi: float = 150.0,
    recorded: Recording | None = None,
) -> None:
    """Report on ``recording``; ``recorded`` is what it holds, when the caller has it in memory already."""
    from phalanx.analysis.report import compute_report, format_report, report_to_json  # start-up: only here
    from phalanx.recording import read_recording  # start-up: only the verbs that read recordings

    rec = recorded if recorded is not None else read_recording(recording)
    rep = compute_report(rec)
    text = report_to_json(rep)
    if write_json is not None:
        write_json.write_text(text + "\n")
        log.info("report written to %s", write_json)
    typer.echo(text if as_json else format_report(rep))
    if figures_dir is not None:
        from phalanx.analysis.figures import write_figures  # matplotlib: seconds of start-up, only here

        paths = write_figures(rec, figures_dir, rep, fmt=fig_format, dpi=dpi)
        log.info("figures written to %s: %s", figures_dir, ", ".join(p.name for p in paths))


@app.command()
def report(
    recording: Annotated[
        Path, typer.Argument(help="MCAP recording from `phalanx sim`, `phalanx record` or `phalanx up`.")
    ],
    json_: JsonOpt = False,
    figures: Annotated[Optional[Path], typer.Option(help="Directory to write the figures into.")] = None,
    format_: Annotated[
        str, typer.Option("--format", help="Figure file format: png, pdf or svg (vector, for papers).")
    ] = "png",
    dpi: Annotated[float, typer.Option(help="Figure resolution [dots per inch] of PNG files; 300 for print.")] = 150.0,
) -> None:
    """Summarise a recording: settling, drift, shape error, mu-hat against the true discrepancies."""
    if not recording.exists():
        fail(f"{recording}: no such recording; run `phalanx sim` first")
    if format_ not in ("png", "pdf", "svg"):
        fail(f"--format {format_!r}: choose png, pdf or svg")
    if not dpi > 0:
        fail(f"--dpi {dpi!r} must be a positive number of dots per inch (e.g. 150, or 300 for print)")
    try:
        _report_and_figures(recording, figures, as_json=json_, fig_format=format_, dpi=dpi)
    except InputError as exc:
        fail(str(exc))


@app.command()
def recover(
    source: Annotated[
        Path,
        typer.Argument(help="MCAP file whose writer crashed (killed recorder or sim): no summary, maybe a torn tail."),
    ],
    out: Annotated[
        Path, typer.Argument(help="New MCAP file to write: finished and indexed, opens in any MCAP reader.")
    ],
    force: Annotated[bool, typer.Option(help="Replace OUT if it exists.")] = False,
) -> None:
    """Copy every complete record of a crashed recording into a finished MCAP file."""
    from phalanx.recording.recover import recover as recover_file  # start-up: only here

    try:
        result = recover_file(source, out, force=force)
    except InputError as exc:
        fail(str(exc))
    for line in result.problems:
        typer.echo(f"  {line}")
    typer.echo(result.line())


@app.command()
def export(
    source: Annotated[Path, typer.Argument(help="Phalanx recording (.mcap) to export; its later segments come along.")],
    ros2: Annotated[
        Path,
        typer.Option(
            "--ros2",
            help=(
                "Write a ROS 2 bag here (CDR, ros2msg schemas): OUT.mcap for one rosbag2 MCAP file, "
                "any other path for a rosbag2 directory that ros2 bag play takes."
            ),
        ),
    ],
    force: Annotated[bool, typer.Option(help="Replace the output if it exists.")] = False,
) -> None:
    """Export a recording for other tools: --ros2 writes a rosbag2 MCAP (docs/ROBOTS.md)."""
    try:
        from phalanx.ros2.bag import export_ros2  # start-up, and rosbags is only needed here
    except ImportError as exc:
        fail(f"--ros2 needs the robots extra ({exc.name} is missing); install it: pip install 'phalanx[robots]'")
    try:
        result = export_ros2(source, ros2, force=force)
    except InputError as exc:
        fail(str(exc))
    typer.echo(result.line())


@app.command()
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
        Optional[int], typer.Option(help="With --plan: number of agents (more than 4: a rigid lattice).")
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
        fail(str(exc))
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


@app.command()
def examples(
    copy: Annotated[
        Optional[Path], typer.Option(help="Copy every example into this directory (created if missing) to edit.")
    ] = None,
) -> None:
    """List the example scenarios shipped with Phalanx (run one by name: `phalanx sim paper_office_motion`)."""
    if copy is not None:
        try:
            paths = copy_examples(copy)
        except InputError as exc:
            fail(str(exc))
        for path in paths:
            typer.echo(str(path))
        return
    for name in example_names():
        mark = " (default)" if name == DEFAULT_EXAMPLE else ""
        typer.echo(f"{name}{mark}: {example_summary(name)}")


register_runtime(app)


def main() -> None:
    try:
        app()
    except InputError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
