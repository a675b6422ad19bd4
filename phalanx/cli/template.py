"""``phalanx agent-template``: the pre-imported process ``phalanx up`` forks its agents from
(hidden; :mod:`phalanx.runtime.template`)."""

from __future__ import annotations

import sys

from phalanx.cli.options import run_guarded


def agent_template() -> None:
    """Import the agent once, then fork one agent per request line on stdin (used by phalanx up)."""
    from phalanx.runtime.template import serve_template  # start-up: each process loads only its own role's modules

    run_guarded(lambda: serve_template(sys.stdin.buffer, sys.stdout.fileno()))
