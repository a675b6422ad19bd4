"""Headless Chromium for the cockpit's browser tests (Playwright driving Debian's chromium)."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from tests.runtime.conftest import make_run_dir, open_client, router, run_dir, start_router  # noqa: F401 - shared fixtures

CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def chromium_path() -> str | None:
    for name in (os.environ.get("PHALANX_CHROMIUM"), "chromium", "chromium-browser", "google-chrome"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed: pip install -e '.[test]' (then .ci/install-browser)")
    exe = chromium_path()
    if exe is None:
        pytest.skip(
            "no Chromium on this machine and none could be installed: run .ci/install-browser "
            "(apt-get install chromium)"
        )
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def start_view(argv: list[str], log_path: Path, timeout_s: float = 60.0) -> tuple[subprocess.Popen, str]:
    """Start ``phalanx view ...`` and return it with the URL it printed (within ``timeout_s``: it
    returns as soon as it is printed; at load 25 a view took more than 20 s to start)."""
    fh = open(log_path, "wb")
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=fh, stdin=subprocess.DEVNULL)
    fh.close()
    deadline = time.monotonic() + timeout_s
    assert proc.stdout is not None
    os.set_blocking(proc.stdout.fileno(), False)
    buf = b""
    while time.monotonic() < deadline:
        chunk = proc.stdout.read() or b""
        buf += chunk
        for line in buf.decode(errors="replace").splitlines():
            if line.startswith("view: open "):
                return proc, line.split("view: open ", 1)[1].strip()
        if proc.poll() is not None:
            break
        time.sleep(0.1)
    stop_view(proc)
    raise AssertionError(
        f"phalanx view printed no URL within {timeout_s} s: {buf!r}; log: {log_path.read_text()[-2000:]}"
    )


def stop_view(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
