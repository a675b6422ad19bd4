"""Suite-wide fixtures."""

from __future__ import annotations

import logging
from collections.abc import Iterator

import pytest


@pytest.fixture(autouse=True)
def _logging_restored() -> Iterator[None]:
    """Each test leaves the root logger as it found it.

    ``phalanx.cli.setup_logging`` points the root handler at the ``sys.stderr`` of the moment,
    which under typer's ``CliRunner`` is a capture stream closed when the call returns; a later
    test's log lines would then fail in ``emit`` ("--- Logging error ---" and a traceback on the
    real stderr) instead of reaching pytest's capture.
    """
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)
