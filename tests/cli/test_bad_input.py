"""Every mistake on the command line ends in one line on stderr naming the option or file, the
value and the fix, with exit status 2, and no traceback.

The numbers are walked, not listed: every numeric option and argument of every verb (from the
typer app's own registration) is given NaN, infinity and, where the option declares a range, a
value beyond it. The paths are the ones people get wrong: a directory where a file goes, a file
that is not there, a place that cannot be written. ``phalanx.cli.main`` runs in this process;
each check fails before anything is started.
"""

from __future__ import annotations

import inspect
import json
import sys
import typing
from pathlib import Path
from typing import Annotated

import pytest
from typer.models import ArgumentInfo, OptionInfo

from phalanx.cli import app, main
from phalanx.cli.options import Range


def _run(argv: list[str], monkeypatch, capsys) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["phalanx", *argv])
    with pytest.raises(SystemExit) as done:
        main()
    out = capsys.readouterr()
    return int(done.value.code or 0), out.out, out.err


def _verbs():
    """``(path before the verb's own options, callback, what follows its options)`` for every verb."""
    for info in app.registered_commands:
        yield [info.name], info.callback, []
    for group in app.registered_groups:
        sub = group.typer_instance
        if sub.registered_callback is not None and sub.registered_callback.callback is not None:
            # the group's own options (operator --listen) go before a verb that needs nothing more
            bare = next(c for c in sub.registered_commands if not any(p[-1] for p in _params(c.callback)))
            yield [group.name], sub.registered_callback.callback, [bare.name or bare.callback.__name__]
        for info in sub.registered_commands:
            yield [group.name, info.name or info.callback.__name__], info.callback, []


def _params(callback):
    """``(name, flag or None for an argument, is a number, its Range, required)`` of a verb's parameters."""
    fn = inspect.unwrap(callback)
    hints = typing.get_type_hints(fn, include_extras=True)
    for name, p in inspect.signature(fn).parameters.items():
        hint = hints[name]
        if typing.get_origin(hint) is not Annotated:
            continue  # typer.Context
        base, *meta = typing.get_args(hint)
        info = next(m for m in meta if isinstance(m, (OptionInfo, ArgumentInfo)))
        flag = None
        if isinstance(info, OptionInfo):
            longs = [d.split("/")[0] for d in info.param_decls or () if d.startswith("--")]
            flag = longs[0] if longs else "--" + name.replace("_", "-")
        number = bool({float, int} & {base, *typing.get_args(base)}) and base is not bool
        limits = next((m for m in meta if isinstance(m, Range)), None)
        yield name, flag, number, limits, p.default is inspect.Parameter.empty


def _beyond(r: Range) -> str:
    for bound, step in ((r.ge, -1), (r.gt, 0), (r.le, 1), (r.lt, 0)):
        if bound is not None:
            return repr(bound + step)
    raise AssertionError(r)


CASES = []
for _path, _callback, _tail in _verbs():
    _all = list(_params(_callback))
    for _name, _flag, _number, _limits, _ in _all:
        if not _number:
            continue
        for _bad in ["nan", "inf", "-inf"] + ([_beyond(_limits)] if _limits is not None else []):
            CASES.append(pytest.param(_path, _all, _name, _bad, _tail, id=f"{' '.join(_path)} {_flag or _name} {_bad}"))


@pytest.mark.parametrize("path,params,name,bad,tail", CASES)
def test_every_numeric_option_refuses_non_finite_and_out_of_range_values(
    path, params, name, bad, tail, monkeypatch, capsys
):
    argv, positional = list(path), []
    for other, flag, number, _, required in params:
        value = bad if other == name else ("1" if number else "x")
        if other != name and not required:
            continue
        if flag is None:
            positional.append(value)
        else:
            argv += [flag, value]
    code, out, err = _run(
        [*argv, "--", *positional, *tail] if positional and not tail else [*argv, *positional, *tail],
        monkeypatch,
        capsys,
    )
    shown = next(flag or other.upper() for other, flag, *_ in params if other == name)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (argv, code, err)
    assert len(lines) == 1 and lines[0].startswith("error: ") and shown in lines[0], err
    assert "Traceback" not in err and out == ""


def test_the_walk_covers_every_verb_and_the_numbers_people_got_wrong():
    ids = {c.id for c in CASES}
    for must in (
        "up --port 0",
        "up --port nan",
        "up --duration inf",
        "sim --duration nan",
        "operator translate --wait -1",
    ):
        assert must in ids, must
    assert {c.values[0][0] for c in CASES} >= {
        "sim",
        "report",
        "up",
        "view",
        "world",
        "operator",
        "compose",
        "validate",
    }


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """A short real recording (ideal sensor, 2 s)."""
    from phalanx.scenario.load import load_scenario
    from phalanx.sim.lockstep import run_lockstep

    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    run_lockstep(load_scenario(None, ['sensor="ideal"']), 2.0, out)
    return out


NOPE = "/proc/phalanx-nope"  # a place nobody can create files in


@pytest.mark.parametrize(
    "argv,says",
    [
        (["report", "{dir}"], "is a directory"),
        (["report", "{dir}/missing.mcap"], "no such recording"),
        (["report", "{rec}", "--figures", NOPE + "/figs"], "--figures"),
        (["recover", "{dir}", "{dir}/x.mcap"], "is a directory"),
        (["recover", "{rec}", NOPE + "/x.mcap"], "does not exist"),
        (["recover", "{rec}", "{dir}"], "is a directory"),
        (["view", "{dir}"], "is a directory"),
        (["view", "{dir}/missing.mcap"], "does not exist"),
        (["sim", "{dir}"], "is a directory"),
        (["sim", "--out", "{rec}", "--duration", "1"], "--force"),
        (["sim", "--out", NOPE + "/x.mcap", "--duration", "1"], NOPE),
        (["validate", "{dir}/missing.toml"], "no such file"),
        (["up", "--run-dir", NOPE + "/run", "--duration", "1"], NOPE),
        (["up", "--run-dir", "{file}", "--duration", "1"], "Not a directory"),
        (["examples", "--copy", NOPE + "/ex"], NOPE),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) else None,
)
def test_bad_paths_end_in_one_line_and_status_2(argv, says, recording, tmp_path, monkeypatch, capsys):
    (tmp_path / "file.txt").write_text("not a directory\n")
    args = [a.format(dir=tmp_path, rec=recording, file=tmp_path / "file.txt") for a in argv]
    before = recording.stat().st_mtime_ns
    code, out, err = _run(["-q", *args], monkeypatch, capsys)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, (args, code, out, err)
    assert lines and lines[-1].startswith("error: ") and says in lines[-1], err
    assert "Traceback" not in err
    assert recording.stat().st_mtime_ns == before  # sim --out without --force left it alone


@pytest.mark.parametrize("verb", ["validate", "sim"])
@pytest.mark.parametrize("text", ["", "# only a comment\n\n"])
def test_an_empty_scenario_is_refused_and_json_errors_are_json_on_stdout(verb, text, tmp_path, monkeypatch, capsys):
    empty = tmp_path / "empty.toml"
    empty.write_text(text)
    code, out, err = _run([verb, str(empty), "--json"], monkeypatch, capsys)
    assert code == 2 and "Traceback" not in err
    answer = json.loads(out)
    assert answer["ok"] is False and "is empty" in answer["error"] and str(empty) in answer["error"]
    assert err.strip() == f"error: {answer['error']}"


def test_a_busy_view_port_is_refused_before_anything_starts(tmp_path, monkeypatch, capsys):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        code, _, err = _run(
            ["up", "--view", "--view-port", str(port), "--run-dir", str(tmp_path / "run")], monkeypatch, capsys
        )
    assert code == 2 and f"--view-port {port} on 127.0.0.1 is in use" in err
    assert not (tmp_path / "run").exists()  # no run directory, no process


@pytest.mark.parametrize("where", ["before", "after"])
def test_the_operators_credentials_work_before_and_after_the_verb(where, tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("PHALANX_CREDENTIALS", raising=False)
    creds = ["--credentials", str(tmp_path / "operator.json")]
    argv = ["operator", *creds, "status"] if where == "before" else ["operator", "status", *creds]
    code, _, err = _run(argv, monkeypatch, capsys)
    assert code == 2 and "No such option" not in err
    assert f"credentials file {tmp_path / 'operator.json'} does not exist" in err
    code, _, err = _run(["operator", "status"], monkeypatch, capsys)
    assert code == 2 and "after the verb, before it, or as PHALANX_CREDENTIALS" in err
