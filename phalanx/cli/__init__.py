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

import sys
from collections.abc import Callable

import typer

from phalanx.cli import (
    agent,
    compose,
    examples,
    export,
    operator,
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
from phalanx.cli.root import app
from phalanx.errors import InputError

# in the order `phalanx --help` lists them: the science first, then the processes of a run
VERBS: list[Callable[..., None]] = [
    sim.sim,
    sweep.sweep,
    report.report,
    recover.recover,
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
    app.command(verb.__name__)(verb)
app.add_typer(operator.app, name="operator")
app.add_typer(topic.app, name="topic")
app.command("up")(up.up)

__all__ = ["app", "main"]


def main() -> None:
    try:
        app()
    except InputError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)
