"""Several "hosts" on one machine: Linux network namespaces joined by veth pairs.

The namespaces, links and addresses (10.77.x.y inside the namespaces only) are made by the test
and removed at the end, also when the test fails. Needs root and iproute2 (``ip``);
:func:`unavailable` says why not, for ``pytest.skip``.

    with Hosts("phx") as hosts:
        hosts.add("hub"); hosts.add("a")
        hosts.link("hub", "a", "10.77.1.1", "10.77.1.2")   # /24, interfaces hosts.iface(...)
        proc = hosts.spawn("a", [sys.executable, "-m", "phalanx", "router", ...], log_path)
        hosts.set_link("a", "hub", up=False)
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
from pathlib import Path

from tests.runtime.helpers import Process, child_env

IP_TIMEOUT_S = 10.0


def unavailable() -> str | None:
    """Why network namespaces cannot be used here, or None if they can."""
    if shutil.which("ip") is None:
        return "no `ip` command (install iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    name = f"phxprobe{secrets.token_hex(3)}"
    try:
        done = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True, timeout=IP_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"ip netns add failed: {exc}"
    if done.returncode != 0:
        return f"ip netns add is not permitted here: {done.stderr.strip()}"
    subprocess.run(["ip", "netns", "delete", name], capture_output=True, timeout=IP_TIMEOUT_S)
    return None


def ip(*args: str, ns: str | None = None) -> str:
    """Run ``ip ARGS`` (inside namespace ``ns`` if given); raise with its stderr on failure."""
    argv = ["ip", *(["-n", ns] if ns else []), *args]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=IP_TIMEOUT_S)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)}: {done.stderr.strip()}")
    return done.stdout


class Hosts:
    """Named network namespaces (``<prefix>-<name>-<random>``), their links and processes."""

    def __init__(self, prefix: str = "phx"):
        self.tag = secrets.token_hex(2)
        self.prefix = prefix
        self.namespaces: dict[str, str] = {}
        self.ifaces: dict[tuple[str, str], str] = {}
        self.processes: list[Process] = []

    def __enter__(self) -> Hosts:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add(self, host: str) -> str:
        ns = f"{self.prefix}-{host}-{self.tag}"
        ip("netns", "add", ns)
        self.namespaces[host] = ns
        ip("link", "set", "lo", "up", ns=ns)
        return ns

    def iface(self, host: str, peer: str) -> str:
        """The name of ``host``'s end of its link to ``peer``."""
        return self.ifaces[(host, peer)]

    def link(self, a: str, b: str, addr_a: str, addr_b: str, prefix_len: int = 24) -> None:
        """A veth pair between hosts ``a`` and ``b`` with the given addresses, both ends up."""
        n = len(self.ifaces) // 2
        ia, ib = f"vx{self.tag}{n}a", f"vx{self.tag}{n}b"
        ip(
            "link",
            "add",
            ia,
            "netns",
            self.namespaces[a],
            "type",
            "veth",
            "peer",
            "name",
            ib,
            "netns",
            self.namespaces[b],
        )
        for host, iface, addr in ((a, ia, addr_a), (b, ib, addr_b)):
            ip("addr", "add", f"{addr}/{prefix_len}", "dev", iface, ns=self.namespaces[host])
            ip("link", "set", iface, "up", ns=self.namespaces[host])
        self.ifaces[(a, b)], self.ifaces[(b, a)] = ia, ib

    def set_link(self, host: str, peer: str, up: bool) -> None:
        """``ip link set <host's end> up|down``: cut or restore the link between two hosts."""
        ip("link", "set", self.iface(host, peer), "up" if up else "down", ns=self.namespaces[host])

    def spawn(self, host: str, argv: list[str], log_path: Path) -> Process:
        """Start ``argv`` inside ``host``'s namespace (``ip netns exec`` execs it: same pid)."""
        proc = Process(["ip", "netns", "exec", self.namespaces[host], *argv], log_path, env=child_env())
        self.processes.append(proc)
        return proc

    def run(self, host: str, argv: list[str], timeout_s: float = 30.0) -> str:
        """Run ``argv`` inside ``host``'s namespace to completion; its stdout (raises on failure)."""
        done = subprocess.run(
            ["ip", "netns", "exec", self.namespaces[host], *argv],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            env=child_env(),
        )
        if done.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} in {host} exited {done.returncode}: {done.stderr.strip()}")
        return done.stdout

    def close(self) -> None:
        for proc in reversed(self.processes):
            proc.stop()
        for ns in self.namespaces.values():
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True, timeout=IP_TIMEOUT_S)
        self.namespaces.clear()
