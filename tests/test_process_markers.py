"""The suite's rule on process markers (tests/conftest.py) holds: an unmarked test that starts a
process or opens a Zenoh session fails at that call; a marked one may."""

from __future__ import annotations

import multiprocessing
import subprocess
import sys

import pytest
import zenoh

from tests.conftest import UnmarkedProcessError


def test_an_unmarked_test_cannot_start_a_process_or_open_a_session():
    with pytest.raises(UnmarkedProcessError, match="add @pytest.mark.multiprocess"):
        subprocess.run([sys.executable, "-c", "pass"], check=True)
    with pytest.raises(UnmarkedProcessError, match="started a process"):
        multiprocessing.get_context("spawn").Process(target=print).start()
    with pytest.raises(UnmarkedProcessError, match="opened a Zenoh session"):
        zenoh.open(zenoh.Config())


@pytest.mark.multiprocess
def test_a_marked_test_may_start_a_process():
    assert subprocess.run([sys.executable, "-c", "print('ran')"], capture_output=True, text=True).stdout == "ran\n"
