"""The root of the ``phalanx`` command: the typer app every verb is added to, the options
before any verb (``-q``, ``-v``, ``--log-level``, ``--version``; after the verb they work too,
:func:`hoist_global_options`) and the one logging setup: results go to stdout, log lines to
stderr."""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from importlib.metadata import version as package_version
from typing import Annotated, Optional

import typer

from phalanx import LOG_FORMAT
from phalanx.cli.options import fail

LOG_LEVELS = ("debug", "info", "warning", "error")

GLOBAL_FLAGS = ("-q", "--quiet", "-v", "--verbose", "--version")
"""The root's options without a value; ``--log-level LEVEL`` takes one (:func:`hoist_global_options`)."""


def hoist_global_options(argv: list[str], takes_value: Callable[[list[str], str], bool] | None = None) -> list[str]:
    """``argv`` (without the program name) with the root's options moved before the verb.

    People write ``phalanx sim X -q`` as often as ``phalanx -q sim X``; no verb has an option of
    those names, so one found after the verb is the root's and goes to the front. ``--`` ends
    the search (what follows is arguments only), and the word after an option that takes a
    value is that value (``--set -q`` stays where it is; the verb then says what is wrong).
    ``takes_value(words_so_far, option)``: whether ``option`` takes a value (default: the app's
    own declarations, :func:`option_takes_value`).
    """
    takes_value = takes_value or option_takes_value
    front: list[str] = []
    rest: list[str] = []
    i = 0
    while i < len(argv):
        word = argv[i]
        if word == "--":
            rest += argv[i:]
            break
        if word in GLOBAL_FLAGS or word.startswith("--log-level="):
            front.append(word)
        elif word == "--log-level" and i + 1 < len(argv):
            front += argv[i : i + 2]
            i += 1
        else:
            rest.append(word)
            if word.startswith("-") and "=" not in word and i + 1 < len(argv) and takes_value(rest[:-1], word):
                rest.append(argv[i + 1])  # its value, whatever it looks like: the verb's to judge
                i += 1
        i += 1
    return front + rest


def option_takes_value(words: list[str], option: str) -> bool:
    """Whether ``option``, met after ``words`` (the verb and its group, then options), takes a
    value, as the app declares it (an unknown option: no; the verb will say so)."""
    import typer.main  # start-up: only when a command line is parsed

    command = typer.main.get_command(app)
    found = [command]
    for word in words:
        sub = getattr(found[-1], "commands", {}).get(word)
        if sub is not None:
            found.append(sub)
    for cmd in reversed(found):
        for param in cmd.params:
            if option in getattr(param, "opts", ()) or option in getattr(param, "secondary_opts", ()):
                return not getattr(param, "is_flag", False) and param.nargs != 0
    return False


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
