"""Every repository path the docs and docstrings cite exists.

A reader who follows a path from the docs must find the file; this test found one cited by the
limits' docs that was never written. It reads README.md, docs/*.md and the
docstrings of every module, class and function under phalanx/, tests/, benchmarks/ and
experiments/, takes each path that starts with one of the repository's top-level directories
and names a file (it has an extension) or a directory (it ends with ``/``), and checks it. A
path with a placeholder (``<run dir>/...``, ``agent-K``) is a pattern, not a path; ``*`` is a
glob that must match something.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TOP = ("phalanx", "tests", "docs", "benchmarks", "experiments", "examples", "docker", ".ci")
PATH = re.compile(r"(?<![\w/.<-])((?:" + "|".join(re.escape(t) for t in TOP) + r")/[\w./*-]*[\w/*])")
GENERATED = ("docker/run", "docker/out")
"""Directories a command makes (ignored by git): cited in the docs as what appears there."""


def cited(text: str) -> list[str]:
    paths = []
    for m in PATH.finditer(text):
        path = m.group(1).rstrip(".")
        follow = text[m.end() : m.end() + 1]
        if follow in ("<", "{") or re.search(r"-[A-Z]\b|<|\{", path):
            continue  # a pattern: agents/agent-K.json, <run dir>/..., {name}
        name = path.rstrip("/").rsplit("/", 1)[-1]
        if not (path.endswith("/") or "." in name):
            continue  # a key expression (phalanx/paper/truth) or a module path, not a file
        paths.append(path)
    return paths


def docstrings(path: Path) -> str:
    tree = ast.parse(path.read_text(), filename=str(path))
    nodes = [tree, *(n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)))]
    return "\n".join(doc for n in nodes if (doc := ast.get_docstring(n, clean=False)))


def sources() -> list[tuple[str, str]]:
    out = [
        (str(p.relative_to(REPO)), p.read_text()) for p in [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    ]
    for top in ("phalanx", "tests", "benchmarks", "experiments"):
        for p in sorted((REPO / top).rglob("*.py")):
            out.append((str(p.relative_to(REPO)), docstrings(p)))
    return out


def exists(path: str) -> bool:
    if path.rstrip("/").startswith(GENERATED):
        return True
    if "*" in path:
        return any(REPO.glob(path))
    return (REPO / path).exists()


def test_the_pattern_finds_paths_and_leaves_keys_and_placeholders():
    text = (
        "see tests/sim/test_limits_sim.py and docs/WIRE.md, `phalanx/core/`, phalanx/<fleet>/scan/<id>, "
        "/phalanx/paper/tf, phalanx/paper/truth, <run dir>/agents/agent-K.json, benchmarks/bench_*.py."
    )
    assert cited(text) == ["tests/sim/test_limits_sim.py", "docs/WIRE.md", "phalanx/core/", "benchmarks/bench_*.py"]
    assert not exists("tests/sim/test_limits_sim.py") and exists("docs/WIRE.md") and exists("benchmarks/bench_*.py")


def test_every_cited_path_exists():
    missing = {}
    for source, text in sources():
        gone = sorted({p for p in cited(text) if not exists(p)})
        if gone:
            missing[source] = gone
    assert missing == {}, f"cited paths that do not exist, by where they are cited: {missing}"
