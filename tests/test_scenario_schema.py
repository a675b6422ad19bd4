"""The scenario schema: every declared range is enforced and reported at its field's path, in
Phalanx's words (never msgspec's), and docs/SCENARIOS.md's tables are the schema's own."""

import tomllib
from pathlib import Path

import msgspec
import msgspec.inspect as mi
import pytest

from phalanx.errors import ScenarioError
from phalanx.scenario import doc as scenario_doc
from phalanx.scenario.parse import parse_scenario_file
from phalanx.scenario.resolve import resolve
from phalanx.scenario.schema import AgentSpec, RobotSpec, ScenarioFile
from phalanx.scenario.validate import example_value

DOC = Path(__file__).resolve().parents[1] / "docs" / "SCENARIOS.md"


def _number(t):
    t = t.type if isinstance(t, mi.Metadata) else t
    if isinstance(t, mi.UnionType):
        members = [m for m in t.types if not isinstance(m, mi.NoneType)]
        return _number(members[0]) if len(members) == 1 else None
    return t if isinstance(t, (mi.IntType, mi.FloatType)) else None


def _out_of_range(t):
    """Values just outside each declared bound, computed from the bound (not from any message)."""
    step = 1 if isinstance(t, mi.IntType) else 0.5
    bad = []
    if t.ge is not None:
        bad.append(t.ge - step)
    if t.gt is not None:
        bad.append(t.gt)
    if t.le is not None:
        bad.append(t.le + step)
    if t.lt is not None:
        bad.append(t.lt)
    return bad


def _minimal_entry(st: mi.StructType) -> dict:
    """A valid entry of a list section: its tag and every required field at an example value."""
    entry = {st.tag_field: st.tag} if st.tag_field else {}
    for f in st.fields:
        if f.required:
            entry[f.encode_name] = tomllib.loads(f"v = {example_value(f.type)}")["v"]
    return entry


def _place(section: scenario_doc.Section, name: str, value):
    """(data, expected dotted path) with ``value`` at field ``name`` of ``section``."""
    if section.name == "top level":
        return {name: value}, name
    parts = section.path.split(".")
    if parts[0] in ("robots", "obstacles", "script") or section.path == "estimators.assignment":
        entry = _minimal_entry(section.struct)
        if parts[0] == "robots":
            entry["id"] = 2
        entry[name] = value
        data: dict = {}
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = [entry]
        where = f"robots.2.{name}" if parts[0] == "robots" and name != "id" else f"{section.path}[0].{name}"
        return data, where
    data = {}
    node = data
    for p in parts:
        node = node.setdefault(p, {})
    node[name] = value
    return data, f"{section.path}.{name}"


CASES = []
for _section in scenario_doc.sections():
    for _f in _section.struct.fields:
        _t = _number(_f.type)
        if _t is not None:
            for _bad in _out_of_range(_t):
                CASES.append((_section, _f.encode_name, _bad))


def test_the_schema_declares_ranges():
    assert len(CASES) > 40


@pytest.mark.parametrize("section, name, bad", CASES, ids=[f"{s.name}.{n}={b}" for s, n, b in CASES])
def test_every_declared_range_is_refused_at_its_path(section, name, bad):
    data, where = _place(section, name, bad)
    with pytest.raises(msgspec.ValidationError):  # msgspec itself refuses it ...
        msgspec.convert(data, ScenarioFile)
    with pytest.raises(ScenarioError) as err:  # ... and Phalanx names the field, the value and the bound
        parse_scenario_file(_toml(data), "t.toml")
    assert err.value.field == where
    message = str(err.value)
    assert f"{where}: {bad!r} must be " in message
    assert "Expected" not in message and "$." not in message


def _toml(data: dict) -> str:
    """Plain data as TOML text via inline tables (enough for these cases)."""

    def value(v):
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, str):
            return f'"{v}"'
        return repr(v)

    return "\n".join(f"{k} = {value(v)}" for k, v in data.items())


@pytest.mark.parametrize(
    "text, field, words",
    [
        ('seed = "x"', "seed", '"x" is a string, not an integer; write e.g. seed = 1'),
        ("[gains]\nc = true", "gains.c", "true is a boolean, not a number; write e.g. c = 1.0"),
        ("[world.lidar]\nbeams = 360.0", "world.lidar.beams", "360.0 is a number, not an integer"),
        ('sensor = "sonar"', "sensor", '"sonar" is not one of: lidar, ideal'),
        (
            '[formation]\nshape = "custom"\nedges = [[1, "a"]]',
            "formation.edges[0][1]",
            '"a" is a string, not an integer',
        ),
        ("[[script]]\nat_s = 1", "script[0].action", "missing; set action to one of: translate, rotate, scale, stop"),
        ('[world]\nformation_offset_m = "x"', "world.formation_offset_m", '"x" is a string, not [x, y]'),
    ],
)
def test_type_errors_name_the_field_and_what_it_takes(text, field, words):
    with pytest.raises(ScenarioError) as err:
        parse_scenario_file(text, "t.toml")
    assert err.value.field == field and words in str(err.value)
    assert "Expected" not in str(err.value)


def test_structs_built_in_code_obey_the_same_ranges():
    with pytest.raises(ScenarioError) as err:
        resolve(ScenarioFile(agent=AgentSpec(rate_hz=0.0)))
    assert err.value.field == "agent.rate_hz"
    with pytest.raises(ScenarioError) as err:
        resolve(ScenarioFile(robots=[RobotSpec(id=3, clock_jitter_s=-1.0)]))
    assert err.value.field == "robots.3.clock_jitter_s"


def test_boundary_values_are_accepted():
    scn = resolve(
        parse_scenario_file(
            "[agent]\nfriction_compensation_m_s = 0\n[world.lidar]\noutlier_probability = 1\n"
            "min_range_m = 0\nbeams = 8\n[[robots]]\nid = 1\nclock_jitter_s = 0"
        )
    )
    assert scn.agent.friction_compensation_m_s == 0 and scn.world.lidar.beams == 8


def test_the_doc_tables_are_the_schema():
    text = DOC.read_text()
    assert scenario_doc.missing_sections(text) == []
    assert scenario_doc.check_or_write(DOC, write=False) is None, (
        "docs/SCENARIOS.md differs from the schema; run phalanx validate --fields --write-doc docs/SCENARIOS.md"
    )
    for name in ("friction_compensation_m_s", "profile", "perception"):
        assert f"| `{name}` |" in text


def test_a_field_added_to_the_schema_shows_up_as_a_stale_doc(tmp_path, monkeypatch):
    class Wider(AgentSpec):
        new_gain: float = 2.0

    text = DOC.read_text()
    stale = tmp_path / "SCENARIOS.md"
    stale.write_text(text)
    real = scenario_doc.sections

    def widened():
        out = []
        for s in real():
            st = mi.type_info(Wider) if s.name == "agent" else s.struct
            out.append(scenario_doc.Section(s.name, s.path, st))
        return out

    monkeypatch.setattr(scenario_doc, "sections", widened)
    problem = scenario_doc.check_or_write(stale, write=False)
    assert problem is not None and "--write" in problem
    assert scenario_doc.check_or_write(stale, write=True) is None
    assert "| `new_gain` | number | `2.0` |" in stale.read_text()


def test_every_table_has_a_meaning_and_every_range_a_word():
    for section in scenario_doc.sections():
        for line in scenario_doc.render_section(section).splitlines()[2:]:
            cells = [c.strip() for c in line.strip("|").split(" | ")]
            assert cells[-1], f"{section.name}: {cells[0]} has no description"
