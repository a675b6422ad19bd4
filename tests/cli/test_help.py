"""Help text keeps its words: what is written in square brackets (units, ``[limits]``,
``[[script]]``) is printed, not taken for terminal markup and dropped. Every verb's options and
arguments are walked from the app's registration and their help rendered."""

from __future__ import annotations

import inspect
import re
import typing

import pytest
from typer.models import ArgumentInfo, OptionInfo
from typer.testing import CliRunner

from phalanx.cli import app
from tests.cli.test_bad_input import _verbs


def _helps(callback) -> list[str]:
    hints = typing.get_type_hints(inspect.unwrap(callback), include_extras=True)
    out = []
    for hint in hints.values():
        for meta in getattr(hint, "__metadata__", ()):
            if isinstance(meta, (OptionInfo, ArgumentInfo)) and meta.help and not getattr(meta, "hidden", False):
                out.append(meta.help.replace("\\[", "["))
    return out


CASES = [
    pytest.param(path, _helps(cb), id=" ".join(path)) for path, cb, _ in _verbs() if any("[" in h for h in _helps(cb))
]


@pytest.mark.parametrize("path,helps", CASES)
def test_bracketed_words_of_the_help_are_printed(path, helps):
    shown = CliRunner().invoke(app, [*path, "--help"], env={"COLUMNS": "1000", "TERMINAL_WIDTH": "1000"}).output
    flat = " ".join(shown.replace("│", " ").split())
    for text in helps:
        for token in re.findall(r"\[+[^\[\]]*\]+", text):
            assert token in flat, f"{' '.join(path)} --help lost {token!r} of {text!r}"


def test_the_walk_finds_the_words_that_were_lost():
    found = {t for _, helps in (c.values for c in CASES) for h in helps for t in re.findall(r"\[+[^\[\]]*\]+", h)}
    assert {"[limits]", "[[script]]", "[m/s; shape frame]", "[dots per inch]"} <= found
