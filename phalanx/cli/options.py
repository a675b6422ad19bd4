"""What several verbs share, defined once: the scenario argument and ``--set``, ``--json``,
``--credentials``, ``--endpoint``, ``--duration``; and how a verb ends on a mistake (:func:`fail`,
:func:`run_guarded`): one line on stderr, exit status 2 for bad input, 1 for a run that cannot go
on, never a traceback."""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, NoReturn, Optional

import typer
import zenoh  # only to say "no router" instead of a traceback (run_guarded)

from phalanx.errors import InputError, RunError
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario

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
        "--set",
        help="Override any scenario field: --set gains.c=0.5 --set robots.2.range_bias_m=0.004 (repeatable; "
        "give every process of a run the same overrides).",
    ),
]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout instead of the text summary.")]
CredentialsOpt = Annotated[
    Path,
    typer.Option(
        "--credentials",
        envvar="PHALANX_CREDENTIALS",
        help="This process's own credentials file, <run dir>/credentials/<user>.json.",
    ),
]
EndpointOpt = Annotated[
    Optional[str],
    typer.Option(
        "--endpoint",
        help="Router endpoint to connect to instead of the one in the credentials "
        "file (e.g. tcp/router:7447 inside a container).",
    ),
]
DurationOpt = Annotated[
    Optional[float],
    typer.Option("--duration", help="Stop after this many seconds of wall time (default: run until SIGINT/SIGTERM)."),
]


def path_not_option(param: typer.CallbackParam, value: Path | None) -> Path | None:
    """A path option's callback: refuse a value that starts with ``-``.

    Click takes the word after ``--out`` as its value even when it is an option, so
    ``--out -p`` wrote a recording named ``-p`` (and a typo'd flag became a file in the working
    directory). A file whose name starts with ``-`` is still reachable by its full path
    (``./-p`` is the same path as ``-p`` once parsed).
    """
    if value is not None and str(value).startswith("-"):
        name = (param.opts or [param.name or "PATH"])[0]
        raise typer.BadParameter(
            f"{str(value)!r} looks like an option, not a path; give {name} a path (a file of that name by its full path)"
        )
    return value


def fail(message: str, code: int = 2) -> NoReturn:
    """Print an error and exit with ``code`` (2: bad input, 1: the run cannot go on), no traceback."""
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


def load(scenario: Path | None, overrides: list[str] | None, **extra: str) -> Scenario:
    """The resolved scenario (the default example when no path is given), ``--set`` overrides and
    ``extra`` fields (``seed="3"``) applied."""
    sets = list(overrides or []) + [f"{k}={v}" for k, v in extra.items()]
    return load_scenario(scenario, sets)


def run_guarded(fn: Callable[[], Any]) -> None:
    """Run ``fn()``; InputError -> exit 2, RunError or a router that cannot be reached -> exit 1."""
    try:
        fn()
    except InputError as exc:
        fail(str(exc))
    except RunError as exc:
        fail(str(exc), 1)
    except zenoh.ZError as exc:
        fail(f"cannot open a Zenoh session ({exc}); is the router running and are the credentials this run's?", 1)


def stop_event(role: str) -> threading.Event:
    """An event that SIGINT and SIGTERM set (the process's clean stop)."""
    stop = threading.Event()
    install_stop_signals(stop, role)
    return stop


def stop_after(stop: threading.Event, duration: float | None) -> None:
    """Set ``stop`` after ``duration`` seconds of wall time (None: never)."""
    if duration is not None:
        if duration <= 0:
            raise InputError(f"--duration {duration!r} must be greater than zero seconds")
        t = threading.Timer(duration, stop.set)
        t.daemon = True
        t.start()
