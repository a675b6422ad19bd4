"""The ``phalanx`` command line: the one entry point of every process, thin shells over the library.

``phalanx <verb>`` (or ``python -m phalanx <verb>``) runs the science (``sim``, ``report``,
``validate``) and every process of a distributed run (``router``, ``world``, ``agent``,
``record``, ``operator``, ``up``). One module per verb; what several share (the scenario
argument, ``--set``, ``--json``, ``--credentials``, ``--endpoint``, ``--duration``, and
:func:`~phalanx.cli.options.fail`) is in :mod:`phalanx.cli.options`, the app and its options
before any verb in :mod:`phalanx.cli.root`. Library code raises
:class:`phalanx.errors.InputError` with a message that names the field and the fix; only the
command line turns it into exit status 2 (:class:`~phalanx.errors.RunError`: 1).
"""

from __future__ import annotations

import errno
import sys
from collections.abc import Callable
from typing import NoReturn

import typer

try:  # typer 0.29 carries its own click, whose errors it does not re-export
    from typer._click import exceptions as click_errors
except ImportError:  # an older typer on click itself
    from click import exceptions as click_errors  # type: ignore[no-redef]

from phalanx.cli import (
    agent,
    compose,
    examples,
    export,
    info,
    logs,
    operator,
    play,
    ps,
    record,
    recover,
    report,
    router,
    sim,
    sweep,
    topic,
    up,
    validate,
    view,
    world,
)
from phalanx.cli.options import checked, file_problem
from phalanx.cli.root import app, hoist_global_options
from phalanx.errors import InputError, RunError

# in the order `phalanx --help` lists them: the science first, then the processes of a run
VERBS: list[Callable[..., None]] = [
    sim.sim,
    sweep.sweep,
    report.report,
    recover.recover,
    info.info,
    play.play,
    export.export,
    validate.validate,
    examples.examples,
    router.router,
    world.world,
    agent.agent,
    record.record,
    view.view,
    compose.compose,
]
for verb in VERBS:
    app.command(verb.__name__)(checked(verb))
for group in (operator.app, topic.app):  # their verbs' numbers are checked the same way
    for registered in group.registered_commands:
        registered.callback = checked(registered.callback) if registered.callback is not None else None
    if group.registered_callback is not None and group.registered_callback.callback is not None:
        group.registered_callback.callback = checked(group.registered_callback.callback)
app.add_typer(operator.app, name="operator")
app.add_typer(topic.app, name="topic")
app.command("up")(checked(up.up))
app.command("ps")(checked(ps.ps))
app.command("logs")(checked(logs.logs))

__all__ = ["app", "main"]


def _error(message: str, code: int) -> NoReturn:
    typer.secho(f"error: {message}", fg=typer.colors.RED, err=True)
    sys.exit(code)


def main() -> None:
    """``phalanx``: every mistake ends in one line on stderr (what, the value, the fix) and exit
    status 2, never a traceback; a run that cannot go on exits 1; Ctrl-C 130."""
    try:
        code = app(args=hoist_global_options(sys.argv[1:]), prog_name="phalanx", standalone_mode=False)
    except click_errors.NoArgsIsHelpError as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click_errors.ClickException as exc:
        ctx = getattr(exc, "ctx", None)
        where = f"; see {ctx.command_path} -h" if ctx is not None else ""
        _error(f"{exc.format_message()}{where}", exc.exit_code)
    except typer.Abort:
        sys.exit(1)
    except InputError as exc:
        _error(str(exc), 2)
    except RunError as exc:
        _error(str(exc), 1)
    except OSError as exc:
        if exc.errno == errno.EPIPE:  # stdout closed early (| head): nothing to say, like any tool
            sys.exit(1)
        _error(file_problem(exc), 2)
    except KeyboardInterrupt:
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
