"""The YAML emitter of the Compose file, read back by PyYAML (YAML 1.1, the reader inside
docker-compose 1.29): every value comes back as it went in, the strings YAML 1.1 would take for
something else included, and the comments sit above what they describe."""

from __future__ import annotations

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from phalanx.runtime import plan as fleet_plan
from phalanx.runtime.compose import compose_for, compose_plan
from phalanx.runtime.yaml_text import dump, scalar

TRICKY = [
    "1000:1000",  # YAML 1.1 sexagesimal: 60001000 unquoted
    "7447:7447",
    "yes",
    "No",
    "on",
    "OFF",
    "y",
    "~",
    "null",
    "0755",
    "1e3",
    "0x1F",
    ".5",
    ".inf",
    "-.5",
    "2026-12-18",
    "1_000",
    "<<",
    "=",
    "-qE",
    "--setup",
    "- item",
    "a: b",
    "#not a comment",
    "key:",
    "",
    " leading space",
    "trailing ",
    'quote " and \\ backslash',
    "line\nbreak\ttab",
    "^ *[0-9]+: [0-9A-F]+:1D17 [0-9A-F]+:[0-9A-F]{4} 0A ",
    "{flow}",
    "[list]",
    "*alias",
    "&anchor",
    "!tag",
    "@at",
    "`tick`",
    "%percent",
    "ünïcode",
    "tcp/0.0.0.0:7447",
    "phalanx:latest",
    "./run/credentials/agent-1.json:/run/phalanx/credentials.json:ro",
]


@pytest.mark.parametrize("text", TRICKY)
def test_each_string_reads_back_as_the_same_string(text):
    assert yaml.safe_load(f"k: {scalar(text)}\n") == {"k": text}


def test_plain_where_nothing_else_can_be_read_and_quoted_elsewhere():
    assert (
        scalar("phalanx:latest") == "phalanx:latest" and scalar("/run/phalanx/agent.json") == "/run/phalanx/agent.json"
    )
    assert scalar("1000:1000") == '"1000:1000"' and scalar("yes") == '"yes"' and scalar("-qE") == '"-qE"'


@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
        max_leaves=20,
    )
)
def test_any_document_of_the_subset_reads_back_the_same(value):
    assert yaml.safe_load(dump({"doc": value})) == {"doc": value}


@pytest.mark.parametrize(
    "kwargs", [{}, {"agents": 9, "publish": "7447"}, {"multihost": True}], ids=["square", "nine", "multihost"]
)
def test_the_compose_files_read_back_as_their_documents_with_a_comment_on_every_service(kwargs):
    text = compose_for(None, **kwargs)
    plan, _, _, setup_argv = compose_plan(None, **kwargs)
    assert yaml.safe_load(text) == fleet_plan.compose_document(plan, setup_argv=setup_argv)
    lines = text.splitlines()
    for name in ["setup", *plan.names]:
        at = lines.index(f"  {name}:")
        assert lines[at - 1].startswith("  # "), f"service {name} has no comment above it"
    assert "  # robot 2's loop on its own clock" in text and "derived from the role table" in text
