"""Files can't take the tools down: hostile and mutated recordings through report, recover, info and view.

Red-team findings: a 136 KB MCAP with one 1.5 GiB chunk took ``report``, ``recover`` and
``view`` to 3.2 GB RSS; deep JSON crashed ``report`` and ``view`` (RecursionError); a log time of
2^64-1 crashed ``report`` (OverflowError). Every tool must skip a bad record with a counted
reason or refuse the file with one line and exit status 2, never a traceback, and hold memory
to the reader's bound (one chunk of at most ``MAX_CHUNK_BYTES``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from phalanx.cli import app
from phalanx.errors import InputError
from phalanx.recording import read_recording
from phalanx.recording.segment_io import MAX_CHUNK_BYTES, chunk_limit
from phalanx.view.replay import Replay
from tests.recording import synthetic
from tests.recording.hostile import CASES, hostile_file, mutations

REPO = Path(__file__).resolve().parents[2]
FUZZ_CASES = 48


@pytest.fixture(scope="module")
def base_recording(tmp_path_factory) -> bytes:
    """A small real recording (synthetic square, 1 KiB chunks so a mutation hits chunk records)."""
    path = tmp_path_factory.mktemp("base") / "base.mcap"
    synthetic.record(path, synthetic.build(scans=False, T=4.0, settle_at=1.0), chunk_size=1024)
    return path.read_bytes()


def _tools_survive(path: Path, tmp: Path) -> dict[str, int]:
    """Run report, recover, info and a replay on ``path``; return each CLI's exit status. Fails on any
    traceback (an exception that is not the CLI's own exit) or an exit status other than 0/1/2."""
    runner = CliRunner()
    out: dict[str, int] = {}
    for name, argv in {
        "report": ["report", str(path)],
        "report-json": ["report", str(path), "--json"],
        "recover": ["recover", str(path), str(tmp / "recovered.mcap"), "--force"],
        "info": ["info", str(path)],
        "info-json": ["info", str(path), "--json"],
    }.items():
        res = runner.invoke(app, argv)
        assert res.exception is None or isinstance(res.exception, SystemExit), (
            f"{name} on {path.name}: {type(res.exception).__name__}: {res.exception}\n{res.output[-2000:]}"
        )
        assert res.exit_code in (0, 1, 2), (name, res.exit_code, res.output[-2000:])
        assert "Traceback" not in res.output
        if res.exit_code == 2:
            errors = [line for line in res.output.splitlines() if line.startswith("error:")]
            assert len(errors) == 1, res.output[-2000:]
        out[name] = res.exit_code
    try:
        replay = Replay(path).open()
    except InputError:
        out["view"] = 2
    else:
        try:
            replay.seek(replay.duration)  # every message through the cockpit's state
            replay.frame()
        finally:
            replay.close()
        out["view"] = 0
    return out


def test_chunk_limit_holds_against_the_file_and_the_cap():
    assert chunk_limit(136 * 1024) < 200 * 2**20
    assert chunk_limit(10 * 2**30) == MAX_CHUNK_BYTES


@pytest.mark.parametrize("indexed", [True, False], ids=["finished", "crashed"])
@pytest.mark.parametrize("case", sorted(set(CASES) - {"chunk-bomb"}))
def test_a_hostile_recording_is_read_with_its_bad_part_skipped_and_counted(case, indexed, tmp_path):
    path = hostile_file(tmp_path / f"{case}.mcap", case, indexed=indexed)
    rec = read_recording(path)
    assert len(rec.truth) >= 5, "the good chunk before the bad part is read"
    assert rec.problems, f"{case}: nothing reported skipped"
    codes = _tools_survive(path, tmp_path)
    assert codes["report"] in (0, 1), codes


def test_a_chunk_bomb_is_skipped_without_decompressing_it(tmp_path):
    path = hostile_file(tmp_path / "bomb.mcap", "chunk-bomb")
    assert path.stat().st_size < 1024 * 1024
    rec = read_recording(path)
    assert any("chunk over the size limit" in p for p in rec.problems), rec.problems
    assert len(rec.truth) == 10  # the good chunks on either side
    _tools_survive(path, tmp_path)


@pytest.mark.multiprocess
@pytest.mark.parametrize("verb", ["report", "recover"])
def test_reading_a_chunk_bomb_stays_within_the_memory_bound(verb, tmp_path):
    path = hostile_file(tmp_path / "bomb.mcap", "chunk-bomb")
    args = [verb, str(path)] + ([str(tmp_path / "out.mcap")] if verb == "recover" else [])
    # the child reports its own peak RSS as it exits, whatever the exit status
    wrapper = (
        "import atexit, resource, runpy, sys; "
        "atexit.register(lambda: sys.stderr.write('peak_rss_kb=%d\\n' % "
        "resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)); "
        f"sys.argv = ['phalanx', *{args!r}]; runpy.run_module('phalanx', run_name='__main__')"
    )
    res = subprocess.run([sys.executable, "-c", wrapper], capture_output=True, cwd=REPO, timeout=120)
    status = res.returncode
    text = (res.stdout + res.stderr).decode(errors="replace")
    peak = [int(line.split("=")[1]) for line in text.splitlines() if line.startswith("peak_rss_kb=")]
    assert peak, text[-2000:]
    rss_mb = peak[0] / 1024
    print(
        f"{verb} of a {path.stat().st_size / 1024:.0f} KB file with a 1.5 GiB chunk: exit {status}, peak RSS {rss_mb:.0f} MB"
    )
    assert status in (0, 1), text[-2000:]
    assert "Traceback" not in text
    assert rss_mb < 400, f"peak RSS {rss_mb:.0f} MB (the chunk was decompressed?)"


@pytest.mark.slow
def test_mutated_recordings_never_take_report_recover_info_or_view_down(base_recording, tmp_path):
    rng = np.random.default_rng(18)
    seen: dict[str, int] = {}
    for name, data in mutations(base_recording, rng, FUZZ_CASES):
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data)
        for tool, code in _tools_survive(path, tmp_path).items():
            seen[f"{tool}={code}"] = seen.get(f"{tool}={code}", 0) + 1
        path.unlink()
    print("exit statuses over the mutations:", dict(sorted(seen.items())))
    assert sum(v for k, v in seen.items() if k.startswith("report=")) == FUZZ_CASES
