"""``phalanx report``: a recording's summary (settling, drift, shape error, mu-hat) and figures,
or a sweep directory's summary, robustness map and line plots."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from phalanx.cli.options import POSITIVE, JsonOpt, fail, path_not_option
from phalanx.errors import InputError

if TYPE_CHECKING:
    from phalanx.recording import Recording

log = logging.getLogger("phalanx")


def report_and_figures(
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


def report(
    recording: Annotated[
        Path, typer.Argument(help="MCAP recording from `phalanx sim`, `phalanx record` or `phalanx up`.")
    ],
    json_: JsonOpt = False,
    figures: Annotated[
        Optional[Path], typer.Option(help="Directory to write the figures into.", callback=path_not_option)
    ] = None,
    format_: Annotated[
        str, typer.Option("--format", help="Figure file format: png, pdf or svg (vector, for papers).")
    ] = "png",
    dpi: Annotated[
        float, typer.Option(help="Figure resolution \\[dots per inch] of PNG files; 300 for print."), POSITIVE
    ] = 150.0,
    metric: Annotated[
        Optional[str],
        typer.Option(help="A sweep directory: the metric to map (default: the sweep file's `metric`)."),
    ] = None,
    x: Annotated[
        Optional[str], typer.Option(help="A sweep directory: the map's x field (default: the first varied).")
    ] = None,
    y: Annotated[
        Optional[str], typer.Option(help="A sweep directory: the map's y field (default: the second varied).")
    ] = None,
) -> None:
    """Summarise a recording (settling, drift, shape error, mu-hat against the true discrepancies),
    or a sweep's directory (its table's summary, a robustness map and line plots)."""
    if not recording.exists():
        fail(f"{recording}: no such recording; run `phalanx sim` first")
    if format_ not in ("png", "pdf", "svg"):
        fail(f"--format {format_!r}: choose png, pdf or svg")
    if not dpi > 0:
        fail(f"--dpi {dpi!r} must be a positive number of dots per inch (e.g. 150, or 300 for print)")
    from phalanx.sweep.table import TABLE  # start-up: only to tell a sweep directory

    if recording.is_dir() and not (recording / TABLE).is_file():
        fail(
            f"{recording} is a directory but not a sweep's (no {TABLE}); give the recording in it "
            f"(e.g. {recording / 'run.mcap'}) or a phalanx sweep output directory"
        )
    if figures is not None:
        try:
            figures.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"--figures {figures}: cannot make the directory ({exc.strerror}); give a writable place")
    try:
        if recording.is_dir():
            _sweep_report(recording, figures, metric, x, y, fig_format=format_, dpi=dpi, as_json=json_)
        else:
            report_and_figures(recording, figures, as_json=json_, fig_format=format_, dpi=dpi)
    except InputError as exc:
        fail(str(exc))


def _sweep_report(
    directory: Path,
    figures_dir: Path | None,
    metric: str | None,
    x: str | None,
    y: str | None,
    *,
    fig_format: str,
    dpi: float,
    as_json: bool,
) -> None:
    """A sweep directory's summary; its map (two varied fields) and a line plot per varied field."""
    from phalanx.analysis import maps  # matplotlib: seconds of start-up, only here
    from phalanx.sweep import table as sweep_table  # start-up: only the sweep verbs
    from phalanx.sweep.runner import saved_metric  # start-up: only the sweep verbs

    tab = sweep_table.read_table(directory)
    if metric is None:
        metric = saved_metric(directory)
    if as_json:
        typer.echo(json.dumps({"table": str(tab.path), "fields": tab.fields, "rows": tab.rows}))
    else:
        typer.echo(sweep_table.summary(tab))
    out = figures_dir if figures_dir is not None else directory / "figures"
    written = []
    if len(tab.fields) >= 2 or (x is not None and y is not None):
        xf = x or tab.fields[0]
        yf = y or next(f for f in tab.fields if f != xf)
        g = sweep_table.grid(tab, xf, yf, metric)
        band = 0.02 if metric in ("final_shape_error_m", "rms_shape_error_m") else None  # the report's band
        fig = maps.map_figure(g.x, g.y, g.median, g.worst, x_label=xf, y_label=yf, metric=metric, threshold=band)
        written.append(maps.save(fig, out / f"map_{metric}.{fig_format}", dpi))
    for field in tab.fields:
        xs, med, bad = sweep_table.line(tab, field, metric)
        fig = maps.line_figure(xs, med, bad, x_label=field, metric=metric)
        written.append(maps.save(fig, out / f"line_{field}_{metric}.{fig_format}", dpi))
    log.info("figures written to %s: %s", out, ", ".join(p.name for p in written))
