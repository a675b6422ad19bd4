"""``phalanx report``: a recording's summary (settling, drift, shape error, mu-hat) and figures."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Optional

import typer

from phalanx.cli.options import POSITIVE, JsonOpt, fail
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
    figures: Annotated[Optional[Path], typer.Option(help="Directory to write the figures into.")] = None,
    format_: Annotated[
        str, typer.Option("--format", help="Figure file format: png, pdf or svg (vector, for papers).")
    ] = "png",
    dpi: Annotated[
        float, typer.Option(help="Figure resolution [dots per inch] of PNG files; 300 for print."), POSITIVE
    ] = 150.0,
) -> None:
    """Summarise a recording: settling, drift, shape error, mu-hat against the true discrepancies."""
    if not recording.exists():
        fail(f"{recording}: no such recording; run `phalanx sim` first")
    if format_ not in ("png", "pdf", "svg"):
        fail(f"--format {format_!r}: choose png, pdf or svg")
    if not dpi > 0:
        fail(f"--dpi {dpi!r} must be a positive number of dots per inch (e.g. 150, or 300 for print)")
    if recording.is_dir():
        fail(f"{recording} is a directory; give the recording in it (e.g. {recording / 'run.mcap'})")
    if figures is not None:
        try:
            figures.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            fail(f"--figures {figures}: cannot make the directory ({exc.strerror}); give a writable place")
    try:
        report_and_figures(recording, figures, as_json=json_, fig_format=format_, dpi=dpi)
    except InputError as exc:
        fail(str(exc))
