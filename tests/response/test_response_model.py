"""Response models (gcs_ptpf.response) and the plant that integrates them: hand-derived numbers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.plant import ResponsePlant
from gcs_ptpf.response import PROFILES, G, ResponseModel, history_length, override, pack, profile

H = 0.001  # physics step


def accel_setpoint(a: list[float]) -> np.ndarray:
    sp = np.zeros((3, 1, 3))
    sp[2, 0] = a
    return sp


def run(model: ResponseModel, sp: np.ndarray, seconds: float, mode: int = 0, t0: float = 10.0,
        a_max: float = 10.0) -> tuple[ResponsePlant, np.ndarray, np.ndarray]:
    """Step one vehicle; returns the plant and the velocity/applied-acceleration histories."""
    p = ResponsePlant(np.zeros((1, 3)), [model], H, a_max)
    vs, acc = [], []
    for k in range(round(seconds / H)):
        p.step(sp, mode, t0 + k * H)
        vs.append(p.Q[0].copy())
        acc.append(p.A[0].copy())
    return p, np.array(vs), np.array(acc)


def test_ideal_one_m_s2_for_two_seconds_gives_two_m_s_and_two_m() -> None:
    p, _, _ = run(PROFILES["ideal"], accel_setpoint([1.0, 0.0, 0.0]), 2.0)
    assert p.Q[0, 0] == pytest.approx(2.0, abs=1e-9)
    assert p.P[0, 0] == pytest.approx(2.0, abs=1e-9)


def test_dead_time_no_response_before_it_and_lag_after() -> None:
    m = ResponseModel("t", dead_time_s=[0.1, 0.1, 0.1], lag_s=[0.05, 0.05, 0.05])
    _, _, acc = run(m, accel_setpoint([2.0, 0.0, 0.0]), 0.5)
    t = (np.arange(acc.shape[0]) + 1) * H
    assert np.all(acc[t < 0.1 - 1e-9, 0] == 0.0)
    # first-order lag: after one time constant past the dead time, 1 - 1/e of the step
    k = round((0.1 + 0.05) / H) - 1
    assert acc[k, 0] == pytest.approx(2.0 * (1 - math.exp(-1)), rel=0.03)


def test_drag_sets_the_terminal_velocity_a_over_c() -> None:
    m = ResponseModel("t", drag_per_s=[1.25, 1.25, 0.0])
    p, _, _ = run(m, accel_setpoint([1.0, 0.0, 0.0]), 8.0)
    assert p.Q[0, 0] == pytest.approx(1.0 / 1.25, rel=1e-3)


def test_jerk_limit_bounds_the_rise_and_tilt_limit_the_level() -> None:
    m = ResponseModel("t", jerk_max=5.0, tilt_max_deg=30.0)
    _, _, acc = run(m, accel_setpoint([8.0, 0.0, 0.0]), 2.0)
    slope = np.diff(acc[:, 0]) / H
    assert slope.max() <= 5.0 * (1 + 1e-9)
    assert acc[:, 0].max() == pytest.approx(G * math.tan(math.radians(30.0)), rel=1e-6)
    # after 0.6 s a +8 m/s^2 step has reached only 5 * 0.6 = 3 m/s^2 (ArduCopter: 2.3-2.9 seen)
    assert acc[int(0.6 / H) - 1, 0] == pytest.approx(3.0, rel=0.01)


def test_spool_up_holds_the_vehicle_first() -> None:
    m = ResponseModel("t", spool_up_s=1.0)
    _, vs, _ = run(m, accel_setpoint([0.0, 0.0, 2.0]), 1.5, t0=0.0)
    assert np.all(vs[: int(0.99 / H), 2] == 0.0)
    assert vs[-1, 2] > 0.5


@pytest.mark.parametrize("name", ["px4", "ardupilot"])
def test_position_setpoint_brings_the_vehicle_there_and_keeps_it(name: str) -> None:
    sp = np.zeros((3, 1, 3))
    sp[0, 0] = [3.0, -2.0, 1.0]
    p, vs, _ = run(PROFILES[name], sp, 20.0, mode=2)
    assert np.allclose(p.P[0], [3.0, -2.0, 1.0], atol=0.02)
    assert np.abs(vs[-2000:]).max() < 0.05


def test_velocity_setpoint_tracked_against_drag() -> None:
    # The onboard integrator removes the drag's steady-state error that an accel setpoint leaves.
    sp = np.zeros((3, 1, 3))
    sp[1, 0] = [1.0, 0.0, 0.0]
    p, _, _ = run(PROFILES["px4"], sp, 40.0, mode=1)
    assert p.Q[0, 0] == pytest.approx(1.0, abs=0.01)


def test_profiles_and_overrides_validate() -> None:
    assert PROFILES["ideal"].is_ideal and not PROFILES["px4"].is_ideal
    assert profile("ardupilot").jerk_max < math.inf
    with pytest.raises(ValueError, match="unknown response profile 'gazebo'"):
        profile("gazebo")
    with pytest.raises(ValueError, match="dead_time_s must be finite"):
        ResponseModel("bad", dead_time_s=[0.1, -1.0, 0.0])
    with pytest.raises(ValueError, match="tilt_max_deg"):
        ResponseModel("bad", tilt_max_deg=0.0)
    m = override(PROFILES["px4"], {"lag_s": 0.2, "onboard": {"pos_p": [2.0, 2.0, 2.0]}})
    assert m.lag_s.tolist() == [0.2, 0.2, 0.2] and m.onboard.pos_p.tolist() == [2.0, 2.0, 2.0]
    assert m.dead_time_s.tolist() == PROFILES["px4"].dead_time_s.tolist()
    R = pack([PROFILES["px4"], PROFILES["ardupilot"]])
    assert R.shape[0] == 2
    assert history_length([PROFILES["px4"]], 0.001) == 118 + 2


def test_each_vehicle_has_its_own_response() -> None:
    p = ResponsePlant(np.zeros((2, 3)), [PROFILES["ideal"], PROFILES["px4"]], H, 10.0)
    sp = np.zeros((3, 2, 3))
    sp[2, :, 0] = 1.0
    for k in range(50):
        p.step(sp, 0, 5.0 + k * H)
    assert p.Q[0, 0] == pytest.approx(0.05) and p.Q[1, 0] == 0.0


def _mission(extra_vehicles: dict, vehicle: list | None = None):
    import tomllib

    from gcs_ptpf.mission import parse_mission

    path = Path(__file__).resolve().parents[2] / "mission_configs" / "paper_flight.toml"
    d = tomllib.loads(path.read_text())
    d["vehicles"].update(extra_vehicles)
    if vehicle is not None:
        d["vehicle"] = vehicle
    return parse_mission(d, "m.toml")


def test_mission_response_profile_overrides_and_per_vehicle() -> None:
    m = _mission({"response": {"profile": "ardupilot", "lag_s": 0.02}},
                 [{"number": 2, "response": {"profile": "px4", "dead_time_s": [0.2, 0.2, 0.0]}}])
    r = m.vehicles.response
    assert r is not None and len(r) == 6
    assert r[0].name == "ardupilot" and r[0].lag_s.tolist() == [0.02] * 3
    assert r[1].name == "px4" and r[1].dead_time_s.tolist() == [0.2, 0.2, 0.0]
    assert r[2] is r[0]


@pytest.mark.parametrize(("section", "message"), [
    ({"response": {"profile": "gazebo"}}, "vehicles.response.profile: must be one of"),
    ({"response": {"profile": "px4", "lag": 0.1}}, "unknown field"),
    ({"response": {"dead_time_s": [0.1, -0.1, 0.0]}}, "vehicles.response.dead_time_s[1]: must be >= 0"),
    ({"params": {"px4": {"COM OF LOSS": 1.0}}}, "a MAVLink parameter name"),
    ({"params": {"px4": {"COM_OF_LOSS_T": "fast"}}}, "vehicles.params.px4.COM_OF_LOSS_T: must be a number"),
])
def test_mission_response_and_params_errors_name_the_field(section: dict, message: str) -> None:
    from gcs_ptpf.errors import MissionError

    with pytest.raises(MissionError) as exc:
        _mission(section)
    assert message in str(exc.value)
