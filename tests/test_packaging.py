"""Phalanx as a library: the example scenarios ship inside the package, are found by name, and
an installed wheel (not the source tree) runs `phalanx sim` from an empty directory."""

import os
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

import phalanx
from phalanx.cli import app
from phalanx.errors import ScenarioError
from phalanx.scenario.examples import DEFAULT_EXAMPLE, example_names, example_path, find_scenario
from phalanx.scenario.load import load_scenario

REPO = Path(__file__).resolve().parents[1]
PACKAGED = Path(phalanx.__file__).resolve().parent / "examples"


def test_the_examples_ship_in_the_package_and_exist_once():
    assert set(example_names()) >= {"paper_static_calibrated", "paper_static_uncalibrated", "paper_office_motion"}
    for name in example_names():
        assert example_path(name).resolve().parent == PACKAGED
    # a clone's examples/ is the package's directory, not a copy
    if (REPO / "examples").exists():
        assert (REPO / "examples").resolve() == PACKAGED
    names = {f"{n}.toml" for n in example_names()}
    skip = {".git", ".venv", "runs", "build", "node_modules"}
    copies = [
        p
        for p in REPO.rglob("*.toml")
        if p.name in names and not skip & set(p.relative_to(REPO).parts) and p.resolve().parent != PACKAGED
    ]
    assert copies == []


def test_an_example_by_name_is_the_same_scenario_as_by_path():
    by_name = load_scenario("paper_office_motion")
    by_path = load_scenario(PACKAGED / "paper_office_motion.toml")
    assert by_name == by_path
    assert load_scenario("paper_office_motion.toml") == by_path
    assert find_scenario(None) == example_path(DEFAULT_EXAMPLE)
    assert load_scenario(None).robots == load_scenario(DEFAULT_EXAMPLE).robots


def test_a_file_in_the_working_directory_wins_over_an_example_of_the_same_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "paper_office_motion").write_text('fleet = "mine"\n')
    assert load_scenario("paper_office_motion").fleet == "mine"


@pytest.mark.parametrize(
    "ref, words",
    [
        ("nope", "no packaged example has that name; give a file or one of: paper_office_motion"),
        (
            "examples/paper_office_motion.toml",
            "to run the packaged example of that name, give just 'paper_office_motion'",
        ),
    ],
)
def test_a_missing_scenario_names_the_examples_not_a_repository_path(tmp_path, monkeypatch, ref, words):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError) as err:
        find_scenario(ref)
    assert words in str(err.value)
    result = CliRunner().invoke(app, ["validate", ref])
    assert result.exit_code == 2 and words in result.output and "Traceback" not in result.output
    assert "docs/" not in result.output


def test_phalanx_examples_lists_and_copies(tmp_path):
    runner = CliRunner()
    listing = runner.invoke(app, ["examples"])
    assert listing.exit_code == 0
    assert [line.split(":")[0] for line in listing.output.splitlines()] == [
        n + (" (default)" if n == DEFAULT_EXAMPLE else "") for n in example_names()
    ]
    copied = runner.invoke(app, ["examples", "--copy", str(tmp_path / "mine")])
    assert copied.exit_code == 0
    for name in example_names():
        assert (tmp_path / "mine" / f"{name}.toml").read_bytes() == example_path(name).read_bytes()
    again = runner.invoke(app, ["examples", "--copy", str(tmp_path / "mine")])
    assert again.exit_code == 2 and "exists; remove it or copy into another directory" in again.output


def _dependency_paths() -> list[str]:
    """Where this interpreter finds Phalanx's dependencies (numpy, msgspec, zenoh, ...)."""
    paths = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"], *site.getsitepackages()}
    return sorted(p for p in paths if Path(p).is_dir())


@pytest.mark.multiprocess
@pytest.mark.timeout(600)
def test_the_wheel_runs_from_an_empty_directory(tmp_path):
    # Build the wheel from a copy of what the sdist holds, so the source tree is not written to.
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(REPO / name, src / name)
    shutil.copytree(REPO / "phalanx", src / "phalanx", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    wheels = tmp_path / "wheels"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)],
        check=True,
        timeout=300,
        capture_output=True,
    )
    (wheel,) = wheels.glob("phalanx-*.whl")
    members = set(zipfile.ZipFile(wheel).namelist())
    assert {f"phalanx/examples/{n}.toml" for n in example_names()} <= members

    # A fresh venv holding only the wheel; its dependencies come from this interpreter's
    # site-packages through a .pth file (an index may be offline in CI), after the venv's own.
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "-q", str(wheel)],
        check=True,
        timeout=300,
        capture_output=True,
    )
    purelib = subprocess.run(
        [py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
        timeout=60,
    ).stdout.strip()
    (Path(purelib) / "_phalanx_test_deps.pth").write_text("\n".join(_dependency_paths()) + "\n")

    empty = tmp_path / "empty"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"

    def run(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(venv / "bin" / "phalanx"), *args], cwd=empty, env=env, capture_output=True, text=True, timeout=300
        )

    where = subprocess.run(
        [py, "-c", "import phalanx; print(phalanx.__file__)"],
        cwd=empty,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(venv), where  # the wheel's copy, not the source tree

    sim = run("sim", "--duration", "5", "--no-figures")
    assert sim.returncode == 0, sim.stderr
    assert (
        f"sim scenario={Path(purelib) / 'phalanx' / 'examples' / 'paper_static_calibrated.toml'}" in sim.stderr
    )  # a log line
    assert (empty / "runs" / "paper_static_calibrated" / "run.mcap").stat().st_size > 0

    validate = run("validate")
    assert validate.returncode == 0 and ": ok: fleet=paper shape=square robots=4" in validate.stdout
    by_name = run("validate", "paper_office_motion")
    assert by_name.returncode == 0 and "fleet=office" in by_name.stdout
    listing = run("examples")
    assert listing.returncode == 0 and "paper_office_motion" in listing.stdout

    (empty / "bad.toml").write_text("[gains]\nc = -1\n")
    bad = run("validate", "bad.toml")
    assert bad.returncode == 2 and "gains.c: -1 must be greater than 0" in bad.stderr
    assert "Traceback" not in bad.stderr and "docs/" not in bad.stderr
