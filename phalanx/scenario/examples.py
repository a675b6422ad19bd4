"""The example scenarios shipped inside the package, and the file a scenario argument names
(a path, or an example's name)."""

from __future__ import annotations

import shutil
from importlib import resources
from importlib.resources.abc import Traversable
from pathlib import Path

from phalanx.errors import InputError, ScenarioError

DEFAULT_EXAMPLE = "paper_static_calibrated"
"""The example every command runs when it is given no scenario: the paper's calibrated square."""


def _examples_dir() -> Traversable:
    return resources.files("phalanx") / "examples"


def example_names() -> list[str]:
    """The packaged example scenarios, by name (file stem), sorted."""
    return sorted(p.name[: -len(".toml")] for p in _examples_dir().iterdir() if p.name.endswith(".toml"))


def example_path(name: str) -> Path:
    """The file of the packaged example ``name`` (``.toml`` optional)."""
    stem = name.removesuffix(".toml")
    path = _examples_dir() / f"{stem}.toml"
    if not path.is_file():
        raise ScenarioError(
            "(scenario)", f"{name!r} is not a packaged example; choose one of: {', '.join(example_names())}"
        )
    return Path(str(path))


def find_scenario(ref: str | Path | None = None) -> Path:
    """The file a scenario argument names: an existing path, else a packaged example's name.

    ``None`` is the default example, :data:`DEFAULT_EXAMPLE`.
    """
    if ref is None or str(ref) == "":
        return example_path(DEFAULT_EXAMPLE)
    path = Path(ref)
    if path.is_file():
        return path
    if path.is_dir():
        raise ScenarioError(
            "(file)",
            "is a directory; name a scenario TOML file or a packaged example (`phalanx examples` lists them)",
            str(path),
        )
    names = example_names()
    stem = path.name.removesuffix(".toml")
    if stem in names:
        if len(path.parts) == 1:
            return example_path(stem)
        raise ScenarioError(
            "(file)",
            f"cannot read: no such file; to run the packaged example of that name, give just {stem!r}",
            str(path),
        )
    raise ScenarioError(
        "(file)",
        f"cannot read: no such file, and no packaged example has that name; give a file or one of: {', '.join(names)}",
        str(path),
    )


def default_scenario_path() -> Path:
    """The packaged default example's file (the paper's calibrated static square)."""
    return find_scenario(None)


def example_summary(name: str) -> str:
    """The first line of the packaged example's leading comment."""
    first = example_path(name).read_text().splitlines()[:1] or [""]
    text = first[0].lstrip("#").strip()
    return text if text.endswith((".", ")")) or not text else text.rstrip(",;:") + " ..."


def copy_examples(dest: str | Path) -> list[Path]:
    """Copy every packaged example into directory ``dest`` (created if missing); never overwrites."""
    out = Path(dest)
    targets = [(example_path(name), out / f"{name}.toml") for name in example_names()]
    taken = [t for _, t in targets if t.exists()]
    if taken:
        raise InputError(f"{taken[0]} exists; remove it or copy into another directory")
    out.mkdir(parents=True, exist_ok=True)
    for src, dst in targets:
        shutil.copyfile(src, dst)
    return [dst for _, dst in targets]
