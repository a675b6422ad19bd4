"""The repository holds what it means to: no file named like an option, nothing stray at the root.

A 2.7 MB recording once sat at the root as a file named ``-p`` (``--out -p`` took the option
for a path, and the file went in with the next commit). The root .gitignore ignores everything
at the root that is not on its list; these tests hold the tracked files to that list.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.multiprocess  # git runs as a process


def _git(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", "-C", str(REPO), *args], capture_output=True, text=True, timeout=30)


@pytest.fixture(scope="module")
def tracked() -> list[str]:
    top = _git("rev-parse", "--show-toplevel")
    if top.returncode != 0 or Path(top.stdout.strip()).resolve() != REPO:
        pytest.skip("not a git checkout of the repository (an unpacked archive)")
    done = _git("ls-files", "-z")
    assert done.returncode == 0, done.stderr
    return [p for p in done.stdout.split("\0") if p]


def allowed_at_root() -> set[str]:
    """The root entries .gitignore lets in: its ``!/name`` lines."""
    lines = (REPO / ".gitignore").read_text().splitlines()
    return {line[2:].rstrip("/") for line in lines if line.startswith("!/")}


def test_no_tracked_path_has_a_part_named_like_an_option(tracked):
    bad = [p for p in tracked if any(part.startswith("-") for part in p.split("/"))]
    assert bad == [], f"tracked files named like an option: {bad}; git rm -- them"


def test_every_tracked_root_entry_is_on_the_root_list(tracked):
    at_root = {p.split("/")[0] for p in tracked}
    allowed = allowed_at_root()
    assert at_root - allowed == set(), "tracked at the root but not allowed in .gitignore (add a !/NAME line)"
    assert allowed - at_root == set(), ".gitignore allows root entries the repository does not have"


def test_the_ignore_rules_keep_stray_root_files_out_and_the_project_in(tracked):
    stray = ["-p", "-p.report.json", "run.mcap", "notes.txt", "figures/shape.png", "core"]
    done = _git("check-ignore", "--no-index", "--", *stray)
    assert sorted(done.stdout.split()) == sorted(stray), done.stdout + done.stderr
    kept = sorted(allowed_at_root() - {"examples"}) + ["phalanx/cli.py", "tests/test_repository.py"]
    done = _git("check-ignore", "--no-index", "--", *kept)
    assert done.stdout.split() == [], f"ignored though the project's own: {done.stdout}"
