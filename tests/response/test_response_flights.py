"""Closed-loop guarantees on realistic vehicle responses, with the negative controls.

The shipped flight missions must hold on the ``px4`` and ``ardupilot`` response profiles (fitted to
real autopilot SITL logs), and the first wave's design (acceleration setpoints, no compensation)
must fail on them, as it failed on the real autopilots: otherwise these tests could not tell.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import pytest

from gcs_ptpf.design.check import check_mission
from gcs_ptpf.mission import Mission, parse_mission
from gcs_ptpf.sim.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ROOT / "mission_configs"


def mission(name: str, **changes: dict[str, Any]) -> Mission:
    """A shipped mission with some sections' keys replaced (``vehicles={"response": {...}}``)."""
    path = MISSIONS / f"{name}.toml"
    data = tomllib.loads(path.read_text())
    for section, values in changes.items():
        data.setdefault(section, {}).update(values)
    return parse_mission(data, str(path))


def first_wave(name: str, profile: str, predict: bool = False) -> Mission:
    """The first wave's design of a shipped mission (acceleration setpoints, a_max 10, K3 15,
    its velocity envelope), flown on ``profile``'s response."""
    path = MISSIONS / f"{name}.toml"
    data = tomllib.loads(path.read_text())
    data["vehicles"]["response"] = {"profile": profile}
    data["flight"].update({"setpoint": "accel", "predict": predict})
    data["controller"]["a_max"] = 10.0
    data["avoidance"].update({"a_brake": 10.0, "K3": [15.0] * 3})
    data["simulation"]["physics_rate"] = 1000.0
    if name == "paper_flight":
        data["envelope"]["velocity"]["rho0"] = [4.5] * 3
    else:
        data["envelope"]["velocity"].update({"rho0": [4.0, 4.0, 5.225], "rho_inf": [3.0] * 3})
    return parse_mission(data, str(path))


def guaranteed(m: dict[str, Any]) -> None:
    v = m["verdict"]
    assert m["violations"] == 0, m["violations"]
    assert m["max_xi1"] < 1 and m["max_xi2"] < 1
    assert v["settled_within_rho_inf"] and v["collision_free"] and v["not_oscillating"]
    assert m["saturated_fraction"] < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper_flight", "field_lawnmower"])
@pytest.mark.parametrize("profile", ["px4", "ardupilot"])
def test_shipped_missions_hold_on_real_responses(name: str, profile: str) -> None:
    m = mission(name, vehicles={"response": {"profile": profile}})
    assert m.flight.setpoint == "position+velocity+accel"
    guaranteed(simulate(m, record=False).metrics)


@pytest.mark.slow
def test_negative_control_first_wave_design_fails_on_px4() -> None:
    """Today's design as the first wave flew it on PX4: the limit cycle (saturated, violations)."""
    m = simulate(first_wave("paper_flight", "px4"), record=False).metrics
    assert m["violations"] > 100
    assert m["saturated_fraction"] > 0.05 and not m["verdict"]["not_oscillating"]
    report = check_mission(first_wave("paper_flight", "px4"))
    assert not report.flyable
    assert not all(f.ok for f in report.findings if f.name.startswith("sampled loop"))


@pytest.mark.slow
def test_negative_control_first_wave_design_diverges_on_ardupilot() -> None:
    m = simulate(first_wave("field_lawnmower", "ardupilot"), record=False).metrics
    assert m["violations"] > 1000 and m["max_xi1"] > 2


@pytest.mark.slow
def test_prediction_reduces_the_violations_of_acceleration_setpoints() -> None:
    without = simulate(first_wave("paper_flight", "px4"), record=False).metrics
    with_p = simulate(first_wave("paper_flight", "px4", predict=True), record=False).metrics
    assert with_p["violations"] < 0.2 * without["violations"]
    assert with_p["saturated_fraction"] < without["saturated_fraction"]


@pytest.mark.slow
def test_check_of_shipped_mission_is_flyable_on_its_declared_response() -> None:
    report = check_mission(mission("paper_flight"))
    assert report.flyable, [f.detail for f in report.findings if not f.ok]
    assert "px4" in report.response
