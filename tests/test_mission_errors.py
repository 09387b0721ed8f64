"""Configuration that used to be silently ignored is refused, naming the field (and the likely typo)."""

from __future__ import annotations

import copy
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from gcs_ptpf.cli import main
from gcs_ptpf.config_reader import Section, similar
from gcs_ptpf.errors import MissionError
from gcs_ptpf.mission import parse_mission

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mission_configs"
SRC = "m.toml"


@pytest.fixture(scope="module")
def paper_dict() -> dict[str, Any]:
    with open(CONFIGS / "paper.toml", "rb") as f:
        return tomllib.load(f)


def broken(base: dict[str, Any], change: Callable[[dict[str, Any]], object]) -> str:
    d = copy.deepcopy(base)
    change(d)
    with pytest.raises(MissionError) as info:
        parse_mission(d, source=SRC)
    return str(info.value)


def test_typo_beside_the_real_key_suggests_it() -> None:
    sec = Section({"K1": [1, 2, 3], "K_1": 4}, "controller", SRC)
    sec.raw("K1")
    sec.raw("K2", None)
    with pytest.raises(MissionError) as info:
        sec.finish()
    assert str(info.value) == f"{SRC}: controller: unknown field 'K_1' (did you mean 'K1'?)"


def test_typo_of_an_optional_key_suggests_the_absent_one() -> None:
    sec = Section({"widht": 2.0}, "filter", SRC)
    sec.raw("width", 1.0)
    with pytest.raises(MissionError, match=r"unknown field 'widht' \(did you mean 'width'\?\)$"):
        sec.finish()


def test_unrelated_unknown_key_has_no_suggestion() -> None:
    sec = Section({"colour": 1}, "filter", SRC)
    sec.raw("width", 1.0)
    with pytest.raises(MissionError) as info:
        sec.finish()
    assert str(info.value) == f"{SRC}: filter: unknown field 'colour'"


def test_similar_is_case_insensitive() -> None:
    assert similar("k1", ["K1", "K2x"]) == "K1"
    assert similar("speed", ["K1", "K2"]) is None


def test_missing_required_key_reports_the_typo(paper_dict: dict[str, Any]) -> None:
    def rename(d: dict[str, Any]) -> None:
        d["controller"]["K_1"] = d["controller"].pop("K1")

    msg = broken(paper_dict, rename)
    assert msg.startswith(f"{SRC}: controller.K_1: unknown field 'K_1' (did you mean 'K1'?")
    assert "controller.K1 is required" in msg


def test_missing_required_key_without_a_typo_is_still_required(paper_dict: dict[str, Any]) -> None:
    msg = broken(paper_dict, lambda d: d["controller"].pop("K1"))
    assert msg == f"{SRC}: controller.K1: is required"


def test_typo_in_a_shipped_mission_section(paper_dict: dict[str, Any]) -> None:
    msg = broken(paper_dict, lambda d: d["controller"].__setitem__("K_2", 1.0))
    assert msg == f"{SRC}: controller: unknown field 'K_2' (did you mean 'K2'?)"


@pytest.mark.parametrize("kind", ["chain", "complete"])
def test_edges_beside_a_built_topology_are_refused(paper_dict: dict[str, Any], kind: str) -> None:
    def change(d: dict[str, Any]) -> None:
        d["topology"] = {"kind": kind, "edges": [[2, 1]], "pinned": [1]}

    msg = broken(paper_dict, change)
    assert msg.startswith(f"{SRC}: topology.edges: kind = \"{kind}\"")
    assert 'kind = "edges"' in msg


def test_chain_with_other_pinned_vehicles_is_refused(paper_dict: dict[str, Any]) -> None:
    msg = broken(paper_dict, lambda d: d.__setitem__("topology", {"kind": "chain", "pinned": [1, 3]}))
    assert msg.startswith(f"{SRC}: topology.pinned:")


def test_chain_with_pinned_vehicle_one_is_accepted(paper_dict: dict[str, Any]) -> None:
    d = copy.deepcopy(paper_dict)
    d["topology"] = {"kind": "chain", "pinned": [1]}
    parse_mission(d, source=SRC)


def test_endpoint_for_a_vehicle_the_mission_does_not_have(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    text = (CONFIGS / "field_lawnmower.toml").read_text(encoding="utf-8")
    mission = tmp_path / "three.toml"
    mission.write_text(text, encoding="utf-8")
    assert main(["run", str(mission), "--endpoint", "7=udpin:0.0.0.0:14546"]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert "--endpoint '7=udpin:0.0.0.0:14546'" in err
    assert "the mission has 3 vehicles" in err and "no vehicle 7" in err


# --- offline size limits ---------------------------------------------------------------------

def _big(paper_dict: dict[str, Any], n: int, on_slot: bool = True) -> dict[str, Any]:
    d = copy.deepcopy(paper_dict)
    d["vehicles"]["count"] = n
    if on_slot:  # spawn on the formation slots: e(0) = 0
        d["vehicles"]["positions"] = [[4.0 * i, 0.0, 3.0] for i in range(1, n + 1)]
        d["vehicles"].pop("spawn", None)
    return d


def test_offline_mission_accepts_more_than_255_vehicles(paper_dict: dict[str, Any]) -> None:
    m = parse_mission(_big(paper_dict, 300), source=SRC)
    assert m.vehicles.count == 300
    assert m.vehicles.specs[-1].sysid == 45  # ids cycle 1..255, unique per link (test_sysid_per_link.py)


def test_initial_error_message_at_250_vehicles_is_summarised(paper_dict: dict[str, Any]) -> None:
    msg = broken(paper_dict, lambda d: d.update(_big(d, 250, on_slot=False)))
    assert len(msg) < 600, len(msg)
    assert msg.count("vehicle ") == 5
    # the worst first: the farthest slot (vehicle 250, X) has the largest |e1(0)| / rho0
    first = msg.split("< rho0; ")[1].split(";")[0]
    assert first.startswith("vehicle 250 axis X"), first
    assert msg.rstrip().endswith("more vehicle/axis pairs")


# --- shipped missions by name ----------------------------------------------------------------

def test_a_shipped_mission_loads_by_name_from_anywhere(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from gcs_ptpf.mission import load_mission
    from gcs_ptpf.shipped import shipped_missions

    monkeypatch.chdir(tmp_path)
    by_name = load_mission("paper_flight")
    assert by_name.name == "paper_flight"
    assert load_mission("paper_flight.toml").source == by_name.source
    names = [m.name for m in shipped_missions()]
    assert {"paper", "paper_intent", "paper_flight", "field_lawnmower"} <= set(names)
    (tmp_path / "paper_flight").write_text("not toml [", encoding="utf-8")  # a local file wins
    with pytest.raises(MissionError, match=r"^paper_flight: not valid TOML"):
        load_mission("paper_flight")


def test_unknown_mission_name_lists_the_shipped_ones(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    from gcs_ptpf.mission import load_mission

    monkeypatch.chdir(tmp_path)
    with pytest.raises(MissionError, match=r"nor a shipped mission: .*paper_flight.*gcs-ptpf missions"):
        load_mission("paper_fligth")


def test_missions_command_lists_name_and_description(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["missions"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("paper_flight "))
    assert "flyable" in line
