"""docs/ARCHITECTURE.md's layer table, as a test: every import of every module, top level or
inside a function, goes down the table, never back up; Zenoh only in runtime (the session module and
the process shells); a function-local import says on its line why it is not at the top."""

from __future__ import annotations

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "phalanx"

# layer -> the Phalanx layers it may import (its own always allowed); "*" = any; a dotted entry
# allows one module of a layer only (agents read their own config, never the scenario file)
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "core": {"errors"},
    "clock": set(),
    "seeding": set(),
    "loop": {"clock"},
    "scenario": {"core", "errors"},
    "network": {"errors", "clock", "loop", "wire", "scenario"},
    "wire": {"errors", "core"},
    "roles": {"errors", "wire"},
    "build": {"seeding", "core", "errors", "scenario", "wire", "clock", "loop", "roles", "world", "agents", "operator"},
    "world": {"seeding", "core", "errors", "scenario", "wire", "clock", "loop", "roles"},
    "agents": {"seeding", "core", "errors", "scenario.agent_config", "wire", "clock", "loop", "roles"},
    "devices": {"agents"},  # the link states a device reports (agents.inputs)
    "ros2": {"agents", "wire", "errors", "scenario", "recording"},  # LaserScan -> LidarSweep; a recording -> a bag
    "operator": {"seeding", "core", "errors", "scenario", "wire", "clock", "loop", "roles"},
    "recording": {
        "errors",
        "wire",
        "scenario",
        "core",
    },  # the reader resolves world/meta's scenario JSON; the Foxglove scene fits the shape
    "analysis": {"core", "errors", "scenario", "wire", "recording"},
    "sim": {
        "seeding",
        "core",
        "errors",
        "scenario",
        "wire",
        "clock",
        "loop",
        "network",
        "roles",
        "build",
        "world",
        "agents",
        "operator",
        "recording",
    },
    "view": {"core", "errors", "scenario", "wire", "clock", "loop", "operator", "recording", "analysis"},
    "api": {"errors", "scenario", "sim", "analysis", "recording"},
    "sweep": {"errors", "scenario", "api"},
    "runtime": {"*"},
    "cli": {"*"},
    "__main__": {"cli", "runtime"},  # runtime.supervisor: a child adopts parent death first
    "__init__": set(),
}
# third-party modules only some layers may touch
RESTRICTED = {
    "zenoh": {"runtime", "cli/options.py"},  # the command line: only to name an unreachable router
    "matplotlib": {"analysis"},
    "typer": {"cli"},
    "rich": {"cli", "runtime"},
    "mcap": {"recording", "runtime"},
    "serial": {"runtime/serial_port.py"},
    "rosbags": {"ros2"},
    "xxhash": {"ros2"},
    "distributed": {"sweep/runner.py"},
}
PURE_CORE = {"numpy", "math", "dataclasses", "typing", "__future__", "phalanx"}


def layer_of(path: pathlib.Path) -> str:
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def imports(path: pathlib.Path) -> list[tuple[int, str, bool]]:
    """``(line, module, at top level)`` of every import in ``path``."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    top |= {id(n) for stmt in tree.body if isinstance(stmt, ast.If) for n in stmt.body}  # TYPE_CHECKING blocks
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module == "phalanx":
            out += [
                (node.lineno, f"phalanx.{a.name}", id(node) in top) for a in node.names
            ]  # from phalanx import roles
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            out.append((node.lineno, node.module or "", id(node) in top))
    return out


MODULES = sorted(PACKAGE.rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_every_import_goes_down_the_layer_table(path):
    layer = layer_of(path)
    assert layer in ALLOWED, (
        f"{path.relative_to(PACKAGE)}: layer {layer!r} is not in the table; add it here and in docs/ARCHITECTURE.md"
    )
    rel = str(path.relative_to(PACKAGE))
    allowed = ALLOWED[layer]
    for line, module, _ in imports(path):
        root, *rest = module.split(".")
        if root == "phalanx" and rest:
            target = rest[0]
            module_of_layer = ".".join(rest[:2])
            assert "*" in allowed or target == layer or target in allowed or module_of_layer in allowed, (
                f"{rel}:{line} imports {module}: {layer} may import only {sorted(allowed)}"
            )
        if root in RESTRICTED:
            places = RESTRICTED[root]
            assert rel in places or layer in places, f"{rel}:{line} imports {root}, allowed only in {sorted(places)}"
        if layer == "core":
            assert root in PURE_CORE, f"{rel}:{line} imports {module}: the core is pure numpy"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_a_function_local_import_says_why(path):
    lines = path.read_text().splitlines()
    for line, module, at_top in imports(path):
        if not at_top:
            text = lines[line - 1]
            block = lines[line - 1 : line + 1]
            assert "#" in text or any("#" in b for b in block), (
                f"{path.relative_to(PACKAGE)}:{line} imports {module} inside a function without saying why"
            )


def test_domain_code_never_parses_wire_bytes():
    for layer in ("agents", "world", "operator", "core"):
        for path in (PACKAGE / layer).glob("*.py"):
            if path.name == "inputs.py":  # the one place an agent's messages become arrays
                continue
            assert "frombuffer" not in path.read_text(), (
                f"{path.relative_to(PACKAGE)} parses bytes; decode in the transport layer"
            )


def loaded_at_import(module: str) -> set[str]:
    """The Phalanx modules that importing ``module`` runs: its imports at top level (not those
    under ``if TYPE_CHECKING``), theirs, and every package on the way."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        parts = name.split(".")
        todo += [".".join(parts[:k]) for k in range(2, len(parts))]  # importing a.b.c runs a.b's __init__ first
        seen.add(name)
        rel = pathlib.Path(*parts[1:])
        path = PACKAGE / rel / "__init__.py" if (PACKAGE / rel).is_dir() else PACKAGE / rel.with_suffix(".py")
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("phalanx."):
                todo.append(node.module or "")
            elif isinstance(node, ast.Import):
                todo += [a.name for a in node.names if a.name.startswith("phalanx.")]
    return seen


def test_an_agent_config_loads_nothing_else_of_the_scenario():
    """What a robot may know is importable without the file's schema, parser or resolver."""
    scenario_modules = {
        m for m in loaded_at_import("phalanx.scenario.agent_config") if m.startswith("phalanx.scenario")
    }
    assert scenario_modules == {
        "phalanx.scenario",
        "phalanx.scenario.agent_config",
        "phalanx.scenario.base",
        "phalanx.scenario.limits",
        "phalanx.scenario.port",
        "phalanx.scenario.network",  # the robot publishes through the network model, if one is set
    }, scenario_modules
    assert "phalanx.scenario.schema" in loaded_at_import("phalanx.scenario.load")  # the walk does see the rest
