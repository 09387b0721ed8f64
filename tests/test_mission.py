"""Missions: TOML files validated into a Mission, errors naming the field:
gcs_ptpf/mission.py, gcs_ptpf/config_reader.py."""

from __future__ import annotations

import copy
import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gcs_ptpf.errors import MissionError
from gcs_ptpf.mission import load_mission, parse_mission

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "mission_configs"
SRC = "m.toml"


@pytest.fixture(scope="module")
def paper_dict() -> dict[str, Any]:
    with open(CONFIGS / "paper.toml", "rb") as f:
        return tomllib.load(f)


def setter(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """A change that sets a dotted field ("obstacles.1.radius": list index 1) to ``value``."""
    *parents, leaf = path.split(".")

    def change(d: dict[str, Any]) -> None:
        node: Any = d
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[leaf] = value

    return change


def broken(base: dict[str, Any], change: Callable[[dict[str, Any]], object]) -> str:
    """The MissionError message for the paper mission with one change applied."""
    d = copy.deepcopy(base)
    change(d)
    with pytest.raises(MissionError) as info:
        parse_mission(d, source=SRC)
    return str(info.value)


# --- the shipped missions ---------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "paper_intent", "paper_flight"])
def test_shipped_missions_load(name: str) -> None:
    m = load_mission(CONFIGS / f"{name}.toml")
    assert m.name == name
    assert m.vehicles.count == 6
    assert m.source.endswith(f"{name}.toml")
    assert m.obstacles.count == 2
    m.law.graph.validate()
    m.validate_initial_errors()
    # delta_i = [4 i, 0, 0], gamma_i = [0, 1, 0]
    np.testing.assert_array_equal(m.law.delta, np.arange(1, 7)[:, None] * np.array([4.0, 0, 0]))
    np.testing.assert_array_equal(m.law.gamma, np.tile([0.0, 1.0, 0.0], (6, 1)))
    np.testing.assert_array_equal(m.reference.position(2.0), [0.0, 2.0, 3.0])
    assert m.physics_rate % m.control_rate == 0


def test_paper_mission_has_the_papers_numbers() -> None:
    m = load_mission(CONFIGS / "paper.toml")
    env = m.law.position_envelope
    np.testing.assert_allclose(env.settling_time, [23.7326, 12.8986, 16.0], atol=1e-4)
    np.testing.assert_array_equal(m.law.controller.K1, [10.0, 15.0, 3.0])
    np.testing.assert_array_equal(m.law.controller.K2, [5.0, 10.0, 10.0])
    assert m.law.avoidance is not None
    np.testing.assert_array_equal(m.law.avoidance.K3, [15.0, 15.0, 15.0])
    assert math.isinf(m.vehicles.plant.a_max) and m.vehicles.plant.lag == 0.0
    assert m.control_rate == 1000.0 and m.control_substeps == 1 and m.delay_steps == 0
    assert (m.law.filter.c0, m.law.filter.c1, m.law.filter.c2) == (2.0, 6.0, 12.0)
    # X, Y of the spawn in [0, 5], Z = 0, reproducible from the seed
    sp = m.vehicles.spawn
    assert np.all((sp[:, :2] >= 0) & (sp[:, :2] <= 5)) and np.all(sp[:, 2] == 0)
    np.testing.assert_array_equal(load_mission(CONFIGS / "paper.toml").vehicles.spawn, sp)


def test_intent_and_flight_missions_differ_where_documented() -> None:
    intent = load_mission(CONFIGS / "paper_intent.toml")
    np.testing.assert_array_equal(intent.obstacles.velocity, [[0.9, 0.5, 0.075], [-0.5, 0.2, 0.0]])
    flight = load_mission(CONFIGS / "paper_flight.toml")
    assert flight.control_rate == 50.0 and flight.control_substeps == 5  # 250 Hz physics
    assert flight.vehicles.plant.a_max == 10.0 and flight.vehicles.plant.lag == 0.05
    assert flight.vehicles.plant.ground and flight.delay_steps == 1
    # flown on PX4's response with position setpoints, under ArduCopter's tilt limit
    assert flight.law.controller.a_max == 5.5
    assert flight.vehicles.response is not None and flight.vehicles.response[0].name == "px4"
    assert flight.flight.setpoint == "position+velocity+accel"


def test_paper_dict_round_trips(paper_dict) -> None:
    m = parse_mission(copy.deepcopy(paper_dict), source=SRC)
    assert m.source == SRC and m.duration == 40.0


# --- errors name the field and the reason ---------------------------------------------------


def test_missing_section_is_named(paper_dict) -> None:
    msg = broken(paper_dict, lambda d: d.pop("controller"))
    assert re.match(rf"^{SRC}: controller: is required$", msg), msg
    msg = broken(paper_dict, lambda d: d["envelope"].pop("velocity"))
    assert re.match(rf"^{SRC}: envelope\.velocity: is required$", msg), msg
    msg = broken(paper_dict, lambda d: d["controller"].pop("K2"))
    assert re.match(rf"^{SRC}: controller\.K2: is required$", msg), msg


def test_unknown_section_typo_is_named(paper_dict) -> None:
    msg = broken(paper_dict, lambda d: d.__setitem__("controler", {"K1": [1.0, 1.0, 1.0]}))
    assert re.match(rf"^{SRC}: unknown section\(s\) 'controler'; known: ", msg), msg


def test_renamed_section_names_the_unknown_one(paper_dict) -> None:
    # the typo is reported before the missing section it hides
    msg = broken(paper_dict, lambda d: d.__setitem__("controler", d.pop("controller")))
    assert "unknown section(s) 'controler'" in msg and "controller" in msg.split("known:")[1]


@pytest.mark.parametrize(
    ("section", "key", "expected"),
    [("avoidance", "dis_safe", "avoidance"), ("controller", "K11", "controller"),
     ("filter", "widht", "filter"), ("mission", "durations", "mission")],
)
def test_unknown_key_in_a_section_is_named(paper_dict, section: str, key: str, expected: str) -> None:
    msg = broken(paper_dict, lambda d: d[section].__setitem__(key, 1.0))
    assert re.match(rf"^{SRC}: {expected}: unknown field '{key}'( \(did you mean '\w+'\?\))?$", msg), msg


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("controller.K1", "ten", r"controller\.K1: must be a list of 3 numbers"),
        ("mission.duration", "40", r"mission\.duration: must be a number, got '40'"),
        ("mission.duration", True, r"mission\.duration: must be a number"),
        ("vehicles.count", 6.0, r"vehicles\.count: must be an integer"),
        ("avoidance.enabled", "yes", r"avoidance\.enabled: must be true or false"),
        ("controller.K1", [10.0, "x", 3.0], r"controller\.K1\[1\]: must be a number"),
        ("controller.K1", [float("nan"), 1.0, 1.0], r"controller\.K1\[0\]: must not be NaN"),
        ("controller.K2", [1.0, 2.0], r"controller\.K2: must be a list of 3 numbers"),
        ("reference", 5, r"reference: expected a table"),
    ],
)
def test_wrong_type_is_named(paper_dict, field: str, value: Any, pattern: str) -> None:
    msg = broken(paper_dict, setter(field, value))
    assert re.match(rf"^{SRC}: {pattern}", msg), msg


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("controller.K2", [5.0, -10.0, 10.0], r"controller\.K2\[1\]: must be > 0, got -10\.0"),
        ("controller.K1", 0.0, r"controller\.K1\[0\]: must be > 0"),
        ("controller.v_max", -1.0, r"controller\.v_max: must be > 0"),
        ("vehicles.lag", -0.05, r"vehicles\.lag: must be >= 0"),
        ("mission.duration", -1.0, r"mission\.duration: must be > 0"),
        ("obstacles.1.radius", -0.25, r"obstacles\[1\]\.radius: must be > 0"),
    ],
)
def test_negative_gain_or_limit_is_named(paper_dict, field: str, value: Any, pattern: str) -> None:
    msg = broken(paper_dict, setter(field, value))
    assert re.match(rf"^{SRC}: {pattern}", msg), msg


@pytest.mark.parametrize(
    ("field", "value", "named"),
    [
        ("avoidance.K3", -1.0, "avoidance.K3[0]"),
        ("avoidance.horizon", -1.0, "avoidance.horizon"),
        ("avoidance.form", "printed", "avoidance.form"),
        ("filter.c0", -2.0, "filter.c0"),
        ("filter.width", 0.0, "filter.width"),
        ("filter.switch", 1, "filter.switch"),
    ],
)
def test_field_errors_inside_filter_and_avoidance_name_the_file_once(
    paper_dict, field: str, value: Any, named: str
) -> None:
    msg = broken(paper_dict, setter(field, value))
    assert msg.startswith(f"{SRC}: {named}: "), msg


def test_filter_constraint_errors_name_the_gain(paper_dict) -> None:
    msg = broken(paper_dict, lambda d: d["filter"].__setitem__("c2", 13.0))
    assert msg.startswith(f"{SRC}: filter.c2 must equal c0 * c1 = 12.0"), msg
    msg = broken(paper_dict, lambda d: d["avoidance"].__setitem__("min_clearance", 2.0))
    assert msg.startswith(f"{SRC}: avoidance.min_clearance must be in (0, dis_saf)"), msg


@pytest.mark.parametrize(("key", "value"), [("speed", -1.0), ("start_speed", 2.0)])
def test_path_parameter_errors_name_the_parameter(paper_dict, key: str, value: float) -> None:
    path = {"kind": "path", "waypoints": [[0.0, 0, 3], [30.0, 0, 3], [30.0, 30, 3]], "speed": 1.0,
            "accel": 1.0, "turn_radius": 4.0}
    msg = broken(paper_dict, lambda d: d.__setitem__("reference", path | {key: value}))
    assert msg.startswith(f"{SRC}: reference.{key}: "), msg


def test_path_geometry_errors_name_the_leg_and_waypoint(paper_dict) -> None:
    short = {"kind": "path", "waypoints": [[0.0, 0, 3], [10.0, 0, 3], [10.0, 1, 3], [20.0, 1, 3]],
             "speed": 1.0, "accel": 1.0, "turn_radius": 4.0}
    msg = broken(paper_dict, lambda d: d.__setitem__("reference", short))
    assert msg.startswith(f"{SRC}: reference.waypoints: leg 2 (waypoints 2-3) is 1.000 m"), msg
    back = short | {"waypoints": [[0.0, 0, 3], [10.0, 0, 3], [0.0, 0, 3]]}
    msg = broken(paper_dict, lambda d: d.__setitem__("reference", back))
    assert "reference.waypoints: waypoint 2: the path reverses" in msg


@pytest.mark.parametrize("level", ["position", "velocity"])
def test_rho0_not_above_rho_inf_is_named(paper_dict, level: str) -> None:
    def change(d: dict[str, Any]) -> None:
        d["envelope"][level]["rho_inf"] = [2.0, 80.0, 1.0]

    msg = broken(paper_dict, change)
    assert re.match(rf"^{SRC}: envelope\.{level}\.rho0: must exceed rho_inf on every axis", msg), msg
    msg = broken(paper_dict, lambda d: d["envelope"][level].__setitem__("l", [0.01, 0.0, 1.0]))
    assert re.match(rf"^{SRC}: envelope\.{level}\.l\[1\]: must be > 0", msg), msg


def test_initial_error_outside_rho0_names_vehicle_and_axis(paper_dict) -> None:
    # Slots: P = P_d(0) + delta = [4 i, 0, 3]; put vehicle 3 30 m east of its slot (rho0_X = 25)
    slots = [[4.0 * i, 0.0, 3.0] for i in range(1, 7)]
    slots[2][0] += 30.0

    def change(d: dict[str, Any]) -> None:
        d["vehicles"]["positions"] = slots

    msg = broken(paper_dict, change)
    assert msg.startswith(f"{SRC}: envelope.position.rho0: the guarantee needs |e(0)| < rho0; "), msg
    assert "vehicle 3 axis X: |e1(0)| = 30.000 m >= rho0 = 25.000 m" in msg
    assert "vehicle 1" not in msg and "axis Y" not in msg and "axis Z" not in msg
    # on the boundary it is refused too (the guarantee needs a strict inequality)
    slots[2][0] = 12.0 + 25.0
    msg = broken(paper_dict, change)
    assert "vehicle 3 axis X" in msg
    slots[2][0] = 12.0 + 24.9
    d = copy.deepcopy(paper_dict)
    change(d)
    parse_mission(d, source=SRC)


def test_initial_error_on_z_for_every_vehicle(paper_dict) -> None:
    # paper spawn is on the ground (z = 0), P_d z = 3: rho0_Z = 2.5 is too small for all six
    msg = broken(paper_dict, lambda d: d["envelope"]["position"].__setitem__("rho0", [25.0, 6.0, 2.5]))
    for i in range(1, 6):  # the worst five are named, then the count of the others
        assert f"vehicle {i} axis Z: |e1(0)| = 3.000 m >= rho0 = 2.500 m" in msg
    assert msg.endswith("; and 1 more vehicle/axis pairs"), msg


@pytest.mark.parametrize(
    ("topology", "pattern"),
    [
        ({"kind": "edges", "pinned": [1], "edges": [[2, 1], [3, 2], [5, 3], [6, 5]]},
         r"topology: Assumption 1 fails: vehicles 4 cannot be reached"),
        ({"kind": "edges", "pinned": [1], "edges": [[2, 1], [3, 2]]},
         r"topology: Assumption 1 fails: vehicles 4, 5, 6 cannot be reached"),
        ({"kind": "edges", "pinned": [], "edges": [[2, 1]]}, r"topology: no vehicle is pinned"),
        ({"kind": "edges", "pinned": [1], "edges": [[2, 2]]}, r"topology: edge 0: vehicle 2 cannot receive"),
        ({"kind": "edges", "pinned": [1], "edges": [[2, 7]]}, r"topology: edge 0: sender 7 is not a vehicle"),
        ({"kind": "edges", "pinned": [1], "edges": [[2, 1], [2, 1]]},
         r"topology: edge 1: 2 <- 1 is given twice"),
        ({"kind": "edges", "pinned": [1], "edges": [[2, 1, -1.0]]}, r"topology: edge 0: weight must be > 0"),
        ({"kind": "edges", "pinned": "1", "edges": [[2, 1]]}, r"topology\.pinned: must be a list"),
        ({"kind": "ring"}, r"topology\.kind: must be one of"),
    ],
)
def test_bad_topology_is_named(paper_dict, topology: dict, pattern: str) -> None:
    msg = broken(paper_dict, lambda d: d.__setitem__("topology", topology))
    assert re.match(rf"^{SRC}: {pattern}", msg), msg


def test_good_explicit_topologies_parse(paper_dict) -> None:
    d = copy.deepcopy(paper_dict)
    d["topology"] = {"kind": "edges", "pinned": [1, 4],
                     "edges": [[2, 1], [3, 2, 0.5], [5, 4], [6, 5], [6, 3]]}
    g = parse_mission(d, source=SRC).law.graph
    assert g.in_weights(2) == {1: 0.5}
    np.testing.assert_array_equal(g.pinning, [1, 0, 0, 1, 0, 0])
    d["topology"] = {"kind": "complete", "pinned": [2]}
    assert parse_mission(d, source=SRC).law.graph.weights.size == 30


@pytest.mark.parametrize(
    ("control", "physics"),
    [(1000.0, 1500.0), (300.0, 1000.0), (1000.0, 500.0), (2000.0, 1000.0), (50.0, 1010.0)],
)
def test_physics_rate_must_be_a_multiple_of_the_control_rate(
    paper_dict, control: float, physics: float
) -> None:
    def change(d: dict[str, Any]) -> None:
        d["control"]["rate"] = control
        d["simulation"]["physics_rate"] = physics

    msg = broken(paper_dict, change)
    assert msg.startswith(f"{SRC}: simulation.physics_rate: must be a whole multiple of control.rate"), msg


def test_physics_rate_multiples_are_accepted(paper_dict) -> None:
    d = copy.deepcopy(paper_dict)
    d["control"]["rate"] = 50.0
    d["simulation"]["physics_rate"] = 1000.0
    assert parse_mission(d, source=SRC).control_substeps == 20


def test_toml_syntax_error_names_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "broken_mission.toml"
    bad.write_text((CONFIGS / "paper.toml").read_text() + "\n[controller\nK1 = 1\n", encoding="utf-8")
    with pytest.raises(MissionError, match=r"broken_mission\.toml: not valid TOML"):
        load_mission(bad)


def test_missing_file_is_named(tmp_path: Path) -> None:
    with pytest.raises(MissionError, match=r"nowhere\.toml: cannot read mission file"):
        load_mission(tmp_path / "nowhere.toml")


def test_field_errors_from_a_file_name_the_file(tmp_path: Path) -> None:
    text = (CONFIGS / "paper.toml").read_text().replace("K1 = [10.0, 15.0, 3.0]", "K1 = [10.0, -15.0, 3.0]")
    p = tmp_path / "neg.toml"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(MissionError, match=rf"^{re.escape(str(p))}: controller\.K1\[1\]: must be > 0"):
        load_mission(p)


def test_mission_errors_are_value_errors() -> None:
    assert issubclass(MissionError, ValueError)
