"""The shipped flight missions, flown live over loopback against the mock's *own* PX4 and
ArduCopter dynamics (sitl_mock/dynamics.py: an independent model, fitted to the real SITL logs
by the mock itself), judged from the mock's ground truth; and the first wave's design, which
must fail there as it failed on the real autopilots.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import pytest
from live_harness import ROOT, fly

from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.response import profile
from gcs_ptpf.vehicle_options import with_response

pytestmark = [pytest.mark.network, pytest.mark.slow]


def on(name: str, autopilot: str, duration: float | None = None) -> Mission:
    """A shipped mission declared for ``autopilot``'s response (what `run` would check)."""
    m = with_response(load_mission(ROOT / "mission_configs" / f"{name}.toml"), profile(autopilot))
    return m if duration is None else replace(m, duration=duration)


def fly_on(mission: Mission, autopilot: str) -> dict[str, Any]:
    mock: dict[str, Any] = {"response": autopilot}
    if autopilot == "ardupilot":
        mock["autopilot"] = "ardupilot"
    f = fly(mission, mock=mock, transport="tcp" if autopilot == "ardupilot" else "udp")
    return f.truth


#: field_lawnmower is flown to 45 s of its 85: take-off, the first pass, the turn and the bird
#: dodge (35-42 s), the hardest part for ArduCopter's jerk-limited response; settled by 15 s
CASES = [("paper_flight", "px4", None), ("paper_flight", "ardupilot", None),
         ("field_lawnmower", "px4", 45.0), ("field_lawnmower", "ardupilot", 45.0)]


@pytest.mark.parametrize(("name", "autopilot", "duration"), CASES)
def test_shipped_mission_holds_on_the_mock_autopilot(name: str, autopilot: str,
                                                     duration: float | None) -> None:
    m = fly_on(on(name, autopilot, duration), autopilot)
    v = m["verdict"]
    assert m["violations"] == 0, (m["violations"], m["max_xi1"], m["max_xi2"])
    assert m["max_xi1"] < 1 and m["max_xi2"] < 1
    assert v["settled_within_rho_inf"] and v["not_oscillating"]
    assert m["saturated_fraction"] < 0.05
    assert v["collision_free"], (m.get("min_separation"), m["collisions"])


def test_negative_control_accel_setpoints_oscillate_on_the_mock_px4() -> None:
    mission = on("paper_flight", "px4", duration=30.0)  # the cycle sets in once Y/Z settle (16 s)
    mission = replace(mission, flight=replace(mission.flight, setpoint="accel"))
    m = fly_on(mission, "px4")
    assert m["violations"] > 0
    assert m["saturated_fraction"] > 0.05 and not m["verdict"]["not_oscillating"]
