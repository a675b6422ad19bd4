"""Health probes of the plan's processes: one ``grep`` over the kernel's socket tables.

A probe runs every few seconds in every container, so it starts no Python: it is ``grep`` (in
every Debian and Python base image) over ``/proc/net/tcp`` and ``/proc/net/tcp6``.
:func:`listening_probe` (the router): a TCP socket of this network namespace listens on the
port. :func:`connected_probe` (every client): a TCP connection of this namespace to a remote
port is established, i.e. the process is connected to its router. In a container the
namespace is the container's, so the probe speaks for its one process; on a host (the shell
launcher waits for the router with it) it speaks for the host.
"""

from __future__ import annotations

from collections.abc import Sequence

TCP_TABLES = ("/proc/net/tcp", "/proc/net/tcp6")
LISTEN = "0A"
ESTABLISHED = "01"


def _port(port: int) -> str:
    if not isinstance(port, int) or not 0 < port < 65536:
        raise ValueError(f"port {port!r} must be an integer in 1..65535")
    return f"{port:04X}"


def listening_probe(port: int, tables: Sequence[str] = TCP_TABLES) -> list[str]:
    """argv that exits 0 iff a TCP socket listens on ``port`` (``sl: local rem st``)."""
    return ["grep", "-qE", rf"^ *[0-9]+: [0-9A-F]+:{_port(port)} [0-9A-F]+:[0-9A-F]{{4}} {LISTEN} ", *tables]


def connected_probe(port: int, tables: Sequence[str] = TCP_TABLES) -> list[str]:
    """argv that exits 0 iff a TCP connection to remote ``port`` is established."""
    return ["grep", "-qE", rf"^ *[0-9]+: [0-9A-F]+:[0-9A-F]{{4}} [0-9A-F]+:{_port(port)} {ESTABLISHED} ", *tables]
