"""``phalanx agent``: robot K from its own configuration file only."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from phalanx.cli.options import CredentialsOpt, DurationOpt, EndpointOpt, run_guarded, stop_after, stop_event


def agent(
    config: Annotated[
        Path,
        typer.Option(
            "--config",
            help="This robot's own configuration, "
            "<run dir>/agents/agent-K.json (written by `phalanx up` or `phalanx compose --setup`); "
            "the agent reads nothing else of the fleet.",
        ),
    ],
    credentials: CredentialsOpt,
    endpoint: EndpointOpt = None,
    duration: DurationOpt = None,
) -> None:
    """Run robot K: its own clock, its own scan only, the control law at 5 Hz, cmd/K + telemetry/K."""
    from phalanx.runtime.agent import (
        serve as serve_agent,  # start-up: each process loads only its own role's modules
    )
    from phalanx.runtime.plan import read_agent_config  # start-up: each process loads only its own role's modules

    def go():
        cfg = read_agent_config(config)
        stop = stop_event(f"agent {cfg.robot}")
        stop_after(stop, duration)
        serve_agent(cfg, credentials, stop, endpoint)

    run_guarded(go)
