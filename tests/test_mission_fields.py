"""One source of defaults: the mission tables' dataclasses (gcs_ptpf/mission_fields.py), which
the parser reads and docs/missions.md must match."""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_ptpf import mission_fields
from gcs_ptpf.config_reader import REQUIRED, Section, default_of, read_fields, read_key, table_fields
from gcs_ptpf.core.avoidance import AvoidanceParams
from gcs_ptpf.core.filters import FilterParams
from gcs_ptpf.errors import MissionError
from gcs_ptpf.mission import FlightSpec, load_mission, parse_mission
from gcs_ptpf.mission_fields import check_doc, doc_rows, documented_defaults

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "missions.md"


@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def paper() -> dict[str, Any]:
    with open(ROOT / "mission_configs" / "paper.toml", "rb") as f:
        return tomllib.load(f)


def _row(text: str, key: str) -> str:
    (line,) = [ln for ln in text.splitlines() if ln.startswith(f"| `{key}`")]
    return line


# --- docs/missions.md against the code ---------------------------------------------------------


def test_doc_table_matches_every_table_default(doc: str) -> None:
    assert check_doc(doc) == []
    # the check covers the tables it claims to, with hand-read values from the doc
    rows = doc_rows(doc)
    assert rows["filter.c1"] == "6" and rows["avoidance.horizon"] == "5"
    assert rows["distributed.max_age"] == "0.1"
    assert len(documented_defaults()) > 100


def test_check_catches_a_wrong_default_in_the_doc(doc: str) -> None:
    # negative control: the same doc with one default changed (filter.c1 6 -> 7)
    line = _row(doc, "filter.c0")
    wrong = doc.replace(line, line.replace("| 2, 6, 12 |", "| 2, 7, 12 |"))
    assert wrong != doc
    problems = check_doc(wrong)
    assert len(problems) == 1 and problems[0].startswith("filter.c1: docs/missions.md says '7'")


def test_check_catches_a_missing_row_an_unknown_key_and_a_changed_rule(doc: str) -> None:
    missing = doc.replace(_row(doc, "flight.jerk_max") + "\n", "")
    assert check_doc(missing) == ["flight.jerk_max: not in docs/missions.md (the code's default: inf)"]
    extra = doc.replace(_row(doc, "flight.hold"), _row(doc, "flight.hold") + "\n| `flight.hodl` | 1 | |")
    assert check_doc(extra) == ["flight.hodl: in docs/missions.md but not a field of any table in the code"]
    rule = doc.replace("| 2 radius + 0.5 |", "| 2 radius + 1 |")
    assert [p.split(":")[0] for p in check_doc(rule)] == ["vehicles.separation"]
    vector = doc.replace("| `formation.velocity_offset` / `velocity_offsets` | [0, 0, 0] |",
                         "| `formation.velocity_offset` / `velocity_offsets` | [0, 1, 0] |")
    assert [p.split(":")[0] for p in check_doc(vector)] == ["formation.velocity_offset"]


def test_check_catches_a_changed_dataclass_default(doc: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # negative control from the code side: the dataclass's default moves, the doc does not
    field = FilterParams.__dataclass_fields__["width"]
    monkeypatch.setattr(field, "default", 0.02)
    assert [p.split(":")[0] for p in check_doc(doc)] == ["filter.width"]


def test_a_new_field_is_a_key_and_must_be_documented(doc: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # "adding a field is one place": a field added to a table's dataclass is read by the parser
    # and missing from the doc until its row is written
    @dataclasses.dataclass(frozen=True)
    class Grown:
        rate: float = dataclasses.field(default=50.0, metadata={"gt": 0})
        hold: str = "zoh"
        newly: float = dataclasses.field(default=0.25, metadata={"ge": 0})

    tables = [t if t.path != "control" else dataclasses.replace(t, cls=Grown)
              for t in mission_fields.tables()]
    monkeypatch.setattr(mission_fields, "tables", lambda: tuple(tables))
    assert check_doc(doc) == ["control.newly: not in docs/missions.md (the code's default: 0.25)"]
    assert read_fields(Section({}, "control", "m.toml"), Grown) == {"rate": 50.0, "hold": "zoh",
                                                                    "newly": 0.25}


# --- the parser reads the dataclasses ----------------------------------------------------------


def test_parser_defaults_are_the_dataclass_defaults(paper: dict[str, Any]) -> None:
    d = copy.deepcopy(paper)
    del d["filter"]
    d["avoidance"] = {}
    m = parse_mission(d, source="m.toml")
    assert m.law.filter == FilterParams()
    av = m.law.avoidance
    assert av is not None
    for f in table_fields(AvoidanceParams):
        if "derived" not in f.metadata:
            np.testing.assert_array_equal(getattr(av, f.name), default_of(AvoidanceParams, f.name))
    assert "flight" not in paper
    for f in table_fields(FlightSpec):
        if "derived" not in f.metadata:
            np.testing.assert_array_equal(getattr(m.flight, f.name), default_of(FlightSpec, f.name))


def test_parser_follows_a_changed_dataclass_default(paper: dict[str, Any],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    # negative control for "one place": with the dataclass's default changed (and no literal
    # left in the parser) the parsed mission changes with it
    d = copy.deepcopy(paper)
    del d["filter"]
    monkeypatch.setattr(FilterParams.__dataclass_fields__["estimator_gain"], "default", 2.5)
    monkeypatch.setattr(AvoidanceParams.__dataclass_fields__["vehicle_lateral"], "default", 0.75)
    d["avoidance"] = {"vehicles": True}
    m = parse_mission(d, source="m.toml")
    assert m.law.filter.estimator_gain == 2.5
    assert m.law.avoidance is not None and m.law.avoidance.vehicle_lateral == 0.75


def test_read_fields_checks_and_derived_defaults() -> None:
    @dataclasses.dataclass(frozen=True, kw_only=True)
    class T:
        k: float = dataclasses.field(default=1.0, metadata={"gt": 0})
        d: float = dataclasses.field(default=5.0, metadata={"derived": "twice k"})
        r: int = dataclasses.field(metadata={"minimum": 1})

    with pytest.raises(MissionError, match=r"^m.toml: t.k: must be > 0, got -1.0$"):
        read_fields(Section({"k": -1.0, "r": 1}, "t", "m.toml"), T, defaults={"d": 0.0})
    with pytest.raises(MissionError, match=r"^m.toml: t.r: is required$"):
        read_fields(Section({}, "t", "m.toml"), T, defaults={"d": 0.0})
    with pytest.raises(TypeError, match="derived default"):  # the parser forgot the rule
        read_fields(Section({"r": 1}, "t", "m.toml"), T)
    got = read_fields(Section({"k": 3.0, "r": 2}, "t", "m.toml"), T,
                      defaults={"d": lambda so_far: 2 * so_far["k"]})
    assert got == {"k": 3.0, "d": 6.0, "r": 2}
    assert default_of(T, "r") is REQUIRED
    assert read_key(Section({}, "t", "m.toml"), T, "k") == 1.0


@pytest.mark.parametrize("path", sorted((ROOT / "mission_configs").glob("**/*.toml")),
                         ids=lambda p: p.name)
def test_every_shipped_mission_parses(path: Path) -> None:
    m = load_mission(path)
    assert m.vehicles.count >= 1 and m.duration > 0
