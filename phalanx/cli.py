"""The ``phalanx`` command line: thin shells over the library.

Library code raises :class:`phalanx.errors.InputError` (scenario files, values) with a message
that names the field and the fix; only this module turns it into exit status 2.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from phalanx.errors import InputError

app = typer.Typer(
    name="phalanx",
    help="Fully distributed multi-robot formation control with online sensor self-calibration.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

ScenarioArg = Annotated[
    Optional[Path],
    typer.Argument(help="Scenario TOML file (default: the paper's calibrated static square, examples/paper_static_calibrated.toml)."),
]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override any scenario field: --set gains.c=0.5 --set robots.2.range_bias_m=0.004 (repeatable)."),
]


def fail(message: str) -> None:
    """Print an input error and exit with status 2 (no traceback)."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=2)


def load(scenario: Path | None, overrides: list[str] | None, **extra: str):
    from phalanx.scenario import default_scenario_path, load_scenario

    path = scenario if scenario is not None else default_scenario_path()
    sets = list(overrides or []) + [f"{k}={v}" for k, v in extra.items()]
    return load_scenario(path, sets)


@app.command()
def sim(
    scenario: ScenarioArg = None,
    duration: Annotated[Optional[float], typer.Option(help="Simulated seconds to run (default: the scenario's duration_s).")] = None,
    seed: Annotated[Optional[int], typer.Option(help="Random seed; the same seed gives the same recording (default: the scenario's).")] = None,
    out: Annotated[Optional[Path], typer.Option(help="MCAP recording to write (default: runs/<scenario>/run.mcap).")] = None,
    sensor: Annotated[Optional[str], typer.Option(help="lidar (ray-cast scans, perception) or ideal (neighbours' range and bearing handed over, fast).")] = None,
    figures: Annotated[bool, typer.Option(help="Also write the report's figures next to the recording.")] = True,
    scans: Annotated[bool, typer.Option(help="Record every LIDAR scan too (large files).")] = False,
    set_: SetOpt = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Run a scenario lock-stepped on simulated time in one process, record it, and report."""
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
    from phalanx.sim.lockstep import run_lockstep

    typer.echo(f"sim scenario={scn.source} fleet={scn.fleet} robots={scn.n} sensor={scn.sensor} seed={scn.seed} duration={total:g}s")
    if progress and sys.stderr.isatty():
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task("simulating", total=total)
            result = run_lockstep(scn, total, out_path, include_scans=scans, progress=lambda t, d: bar.update(task, completed=t))
    else:
        result = run_lockstep(scn, total, out_path, include_scans=scans)
    typer.echo(f"recorded {out_path} ({sum(result.ticks.values())} agent ticks, {result.scans} scans)")
    _report_and_figures(out_path, out_path.parent / "figures" if figures else None, as_json=False, write_json=out_path.with_suffix(".report.json"))


def _report_and_figures(recording: Path, figures_dir: Path | None, as_json: bool, write_json: Path | None = None,
                        fig_format: str = "png", dpi: float = 150.0) -> None:
    from phalanx.analysis.report import compute_report, format_report, report_to_json
    from phalanx.recording import read_recording

    rec = read_recording(recording)
    rep = compute_report(rec)
    text = report_to_json(rep)
    if write_json is not None:
        write_json.write_text(text + "\n")
    if as_json:
        typer.echo(text)
    else:
        typer.echo(format_report(rep))
        if write_json is not None:
            typer.echo(f"report written to {write_json}")
    if figures_dir is not None:
        from phalanx.analysis.figures import write_figures

        paths = write_figures(rec, figures_dir, rep, fmt=fig_format, dpi=dpi)
        if not as_json:
            typer.echo(f"figures written to {figures_dir}: {', '.join(p.name for p in paths)}")


@app.command()
def report(
    recording: Annotated[Path, typer.Argument(help="MCAP recording from `phalanx sim`, `phalanx record` or `phalanx up`.")],
    json_: Annotated[bool, typer.Option("--json", help="Print one JSON object instead of the summary.")] = False,
    figures: Annotated[Optional[Path], typer.Option(help="Directory to write the figures into.")] = None,
    format_: Annotated[str, typer.Option("--format", help="Figure file format: png, pdf or svg (vector, for papers).")] = "png",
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
def validate(
    scenario: ScenarioArg = None,
    set_: SetOpt = None,
) -> None:
    """Check a scenario file and print what it resolves to (shape, estimator assignment, robots)."""
    try:
        scn = load(scenario, set_)
    except InputError as exc:
        fail(str(exc))
    typer.echo(f"{scn.source}: ok: fleet={scn.fleet} shape={scn.shape_name} robots={scn.n} edges={len(scn.edges)} sensor={scn.sensor}")
    for (a, b), d, (ta, tb) in zip(scn.edges, scn.distances_m, scn.estimates):
        by = [r for r, flag in ((a, ta), (b, tb)) if flag]
        who = "nobody" if not by else (" and ".join(f"robot {r}" for r in by))
        typer.echo(f"  edge {a}-{b}: d = {d:.3f} m, estimated by {who}")


def _register_runtime() -> None:
    from phalanx.runtime.commands import register

    register(app)


_register_runtime()


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    logging.getLogger("zenoh").setLevel(logging.WARNING)
    try:
        app()
    except InputError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
