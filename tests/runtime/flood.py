"""An idle-connection flood against a router, as an attacker without credentials would run it.

``python -m tests.runtime.flood HOST PORT N SECONDS`` opens ``N`` TCP connections to
``HOST:PORT`` that never send a byte, and for ``SECONDS`` replaces every one the router closes
(topped up), then closes them all. It prints ``flood ready n=<N>`` once the first ``N`` are open
and ``flood done opened=<total> closed_by_router=<count>`` at the end. Loopback or a test's own
network namespace only.
"""

from __future__ import annotations

import resource
import selectors
import socket
import sys
import time


def _raise_fd_limit(n: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = min(hard, max(soft, n + 64))
    if want > soft:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


def _connect(host: str, port: int) -> socket.socket | None:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.settimeout(1.0)
    try:
        s.connect((host, port))
    except OSError:
        s.close()
        return None
    s.setblocking(False)
    return s


def flood(host: str, port: int, n: int, seconds: float) -> tuple[int, int]:
    """Hold ``n`` idle connections open for ``seconds`` [s], topping up; returns (opened, closed)."""
    _raise_fd_limit(n)
    sel = selectors.DefaultSelector()
    opened = closed = 0
    live: set[socket.socket] = set()
    deadline = time.monotonic() + seconds
    announced = False
    try:
        while time.monotonic() < deadline:
            while len(live) < n and time.monotonic() < deadline:
                s = _connect(host, port)
                if s is None:
                    time.sleep(0.01)
                    break
                live.add(s)
                sel.register(s, selectors.EVENT_READ)
                opened += 1
            if not announced and len(live) >= n:
                print(f"flood ready n={n}", flush=True)
                announced = True
            for key, _ in sel.select(timeout=0.05):
                s = key.fileobj
                try:
                    data = s.recv(4096)
                except BlockingIOError:
                    continue
                except OSError:
                    data = b""
                if not data:  # the router closed it: replace it
                    sel.unregister(s)
                    s.close()
                    live.discard(s)
                    closed += 1
    finally:
        for s in live:
            s.close()
        sel.close()
    return opened, closed


def main(argv: list[str]) -> int:
    host, port, n, seconds = argv[0], int(argv[1]), int(argv[2]), float(argv[3])
    opened, closed = flood(host, port, n, seconds)
    print(f"flood done opened={opened} closed_by_router={closed}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
