"""What several verbs share, defined once: the scenario argument and ``--set``, ``--json``,
``--credentials``, ``--endpoint``, ``--duration``; and how a verb ends on a mistake (:func:`fail`,
:func:`run_guarded`): one line on stderr, exit status 2 for bad input, 1 for a run that cannot go
on, never a traceback."""

from __future__ import annotations

import errno
import functools
import inspect
import json
import math
import threading
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, NoReturn, Optional

import typer
import zenoh  # only to say "no router" instead of a traceback (run_guarded)
from typer.models import ArgumentInfo, OptionInfo

from phalanx.errors import InputError, RunError
from phalanx.runtime.lifecycle import install_stop_signals
from phalanx.scenario.load import load_scenario
from phalanx.scenario.schema import Scenario


@dataclass(frozen=True)
class Range:
    """The values a numeric option takes, declared on it beside its ``typer.Option``:
    ``Annotated[float, typer.Option(...), Range(gt=0)]``. Every number is also finite (no option
    takes NaN or infinity); :func:`checked` enforces both before a verb runs."""

    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None

    def words(self) -> str:
        parts = [(self.ge, "at least"), (self.gt, "greater than"), (self.le, "at most"), (self.lt, "less than")]
        return " and ".join(f"{word} {v:g}" for v, word in parts if v is not None)

    def holds(self, v: float) -> bool:
        return not (
            (self.gt is not None and v <= self.gt)
            or (self.ge is not None and v < self.ge)
            or (self.lt is not None and v >= self.lt)
            or (self.le is not None and v > self.le)
        )


PORT = Range(ge=1, le=65535)
"""A TCP port to listen on or connect to."""
PORT_OR_ANY = Range(ge=0, le=65535)
"""A TCP port to listen on, 0 picking a free one."""
POSITIVE = Range(gt=0)
NON_NEGATIVE = Range(ge=0)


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
    POSITIVE,
]


def _flag(name: str, hint: Any) -> str:
    """How the user writes parameter ``name``: an argument's NAME, an option's first ``--long`` name."""
    for meta in getattr(hint, "__metadata__", ()):
        if isinstance(meta, ArgumentInfo):
            return name.upper()
        if isinstance(meta, OptionInfo):
            longs = [d.split("/")[0] for d in meta.param_decls or () if d.startswith("--")]
            if longs:
                return longs[0]
    return "--" + name.replace("_", "-")


def checked(fn: Callable[..., Any]) -> Callable[..., Any]:
    """``fn`` (a verb) with its numbers checked first: every float finite, every number within its
    :class:`Range`; otherwise one line naming the option, the value and the range, exit 2."""
    hints = typing.get_type_hints(fn, include_extras=True)
    rules: list[tuple[str, str, Range | None]] = []
    for name in inspect.signature(fn).parameters:
        hint = hints.get(name)
        base = typing.get_args(hint)[0] if typing.get_origin(hint) is Annotated else hint
        if float not in (base, *typing.get_args(base)) and int not in (base, *typing.get_args(base)):
            continue
        limits = [m for m in getattr(hint, "__metadata__", ()) if isinstance(m, Range)]
        rules.append((name, _flag(name, hint), limits[0] if limits else None))

    @functools.wraps(fn)
    def verb(*args: Any, **kwargs: Any) -> Any:
        for name, flag, limits in rules:
            value = kwargs.get(name)
            if value is None or isinstance(value, bool):
                continue
            if isinstance(value, float) and not math.isfinite(value):
                fail(
                    f"{flag} {value!r} is not a finite number; give a number" + (f" {limits.words()}" if limits else "")
                )
            if limits is not None and not limits.holds(value):
                fail(f"{flag} {value!r} is out of range; give a number {limits.words()}")
        return fn(*args, **kwargs)

    return verb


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


def fail(message: str, code: int = 2, *, as_json: bool = False) -> NoReturn:
    """Print an error and exit with ``code`` (2: bad input, 1: the run cannot go on), no traceback.
    ``as_json`` (a verb's ``--json``): stdout gets ``{"ok": false, "error": message}`` too."""
    if as_json:
        typer.echo(json.dumps({"ok": False, "error": message}))
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    raise typer.Exit(code=code)


def load(scenario: Path | None, overrides: list[str] | None, **extra: str) -> Scenario:
    """The resolved scenario (the default example when no path is given), ``--set`` overrides and
    ``extra`` fields (``seed="3"``) applied."""
    sets = list(overrides or []) + [f"{k}={v}" for k, v in extra.items()]
    return load_scenario(scenario, sets)


def file_problem(exc: OSError) -> str:
    """A file that cannot be read or written, in one line: which, why, and what to do."""
    what = f"{exc.filename}: " if exc.filename is not None else ""
    return f"{what}{exc.strerror or exc}; check the path (an existing file to read, a writable place to write)"


def run_guarded(fn: Callable[[], Any]) -> None:
    """Run ``fn()``; InputError or a file that cannot be used -> exit 2, RunError or a router
    that cannot be reached -> exit 1."""
    try:
        fn()
    except InputError as exc:
        fail(str(exc))
    except OSError as exc:
        if exc.errno == errno.EPIPE:
            raise
        fail(file_problem(exc))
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
