"""Health probes of the plan's processes, from the kernel's socket tables (no Zenoh session).

``phalanx health --listening 7447`` (the router): a TCP socket of this network namespace
listens on port 7447. ``phalanx health --connected 7447`` (every client): a TCP connection of
this namespace to a remote port 7447 is established, i.e. the process is connected to its
router. In a container the namespace is the container's, so the probe speaks for its one
process; on a host it speaks for the host.
"""

from __future__ import annotations

from pathlib import Path

TCP_TABLES = (Path("/proc/net/tcp"), Path("/proc/net/tcp6"))
LISTEN = "0A"
ESTABLISHED = "01"


def tcp_sockets(tables=TCP_TABLES) -> list[tuple[str, int, str, int, str]]:
    """``(local address hex, local port, remote address hex, remote port, state hex)`` per socket."""
    out = []
    for table in tables:
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if len(f) < 4:
                continue
            (la, lp), (ra, rp) = f[1].split(":"), f[2].split(":")
            out.append((la, int(lp, 16), ra, int(rp, 16), f[3]))
    return out


def listening(port: int, tables=TCP_TABLES) -> bool:
    return any(lp == port and st == LISTEN for _, lp, _, _, st in tcp_sockets(tables))


def connected(port: int, tables=TCP_TABLES) -> bool:
    return any(rp == port and st == ESTABLISHED for _, _, _, rp, st in tcp_sockets(tables))
