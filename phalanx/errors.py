"""Phalanx's error hierarchy, in one module.

The library raises these with a message that names the offending value and the fix; only the
command line turns them into exit codes (status 2 for bad input, 1 for a run that cannot go
on). This module imports nothing, so the pure core may use it.
"""


class PhalanxError(Exception):
    """Base of every error Phalanx raises on purpose."""


class InputError(PhalanxError):
    """Bad input from a user: a scenario file, a command-line value, an operator script.

    The command line prints the message and exits with status 2.
    """


class RunError(PhalanxError):
    """A run cannot go on through no fault of the command typed: no router to reach, no fleet
    heard. The command line prints the message and exits with status 1."""


class ScenarioError(InputError):
    """A scenario file (or an override) is invalid. ``field`` is the dotted path of the bad field."""

    def __init__(self, field: str, message: str, source: str | None = None):
        self.field = field
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field}: {message}")


class LimitError(InputError):
    """A command beyond the fleet's ``[limits]`` (the message names the limit and the fix)."""


class ShapeError(InputError):
    """A formation graph or shape is unusable (not rigid, degenerate, inconsistent)."""


class AssignmentError(InputError):
    """An estimator assignment breaks the rules (a loop, or a robot controlling > 2 edges)."""


class WireError(PhalanxError):
    """A message on the wire could not be decoded or failed validation (dropped, counted)."""
