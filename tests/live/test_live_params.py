"""[vehicles.params]: read, set where different, confirmed by PARAM_VALUE, restored after the flight.

Over loopback against mock PX4 vehicles, judged from the two-way .tlog (every PARAM_SET sent and
every PARAM_VALUE echoed) and from the run's events.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from live_harness import fly, paper_dict
from pymavlink import mavutil

from gcs_ptpf.errors import StartupError
from gcs_ptpf.mission import parse_mission

pytestmark = pytest.mark.network


def with_params(params: dict[str, float], duration: float = 2.0):
    d = paper_dict()
    d["mission"]["duration"] = duration
    d["vehicles"]["count"] = 2
    d["vehicles"]["params"] = {"px4": params}
    return parse_mission(d, "paper_flight+params")


def param_history(tlog: Path, name: str) -> tuple[list[float], list[float]]:
    """(values set by the ground station, values echoed by vehicle 1), in log order."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    sets, echoes = [], []
    while (m := conn.recv_match(type=["PARAM_SET", "PARAM_VALUE"])) is not None:
        pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
        if pid.rstrip("\0") != name:
            continue
        if m.get_type() == "PARAM_SET" and m.target_system == 1:
            sets.append(round(m.param_value, 4))
        elif m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == 1:
            echoes.append(round(m.param_value, 4))
    return sets, echoes


def test_params_are_set_confirmed_and_restored(tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    f = fly(with_params({"COM_OF_LOSS_T": 0.5}), tlog=tlog)
    assert f.result is not None
    sets, echoes = param_history(tlog, "COM_OF_LOSS_T")
    assert sets == [0.5, 1.0]  # set for the flight, then the old value back
    assert echoes[0] == 1.0 and 0.5 in echoes and echoes[-1] == 1.0
    changed = [e for e in f.runner.events if e["kind"] == "param_set"]
    assert {(e["vehicle"], e["name"], e["old"], e["new"]) for e in changed} == {
        (1, "COM_OF_LOSS_T", 1.0, 0.5), (2, "COM_OF_LOSS_T", 1.0, 0.5)}


def test_a_parameter_already_right_is_not_set(tmp_path: Path) -> None:
    tlog = tmp_path / "run.tlog"
    f = fly(with_params({"COM_OF_LOSS_T": 1.0}), tlog=tlog)
    assert f.result is not None
    sets, _ = param_history(tlog, "COM_OF_LOSS_T")
    assert sets == []
    assert not [e for e in f.runner.events if e["kind"] == "param_set"]


def test_an_unknown_parameter_refuses_the_start_before_arming() -> None:
    f = fly(with_params({"NO_SUCH_PARAM": 1.0}), expect_error=True)
    assert isinstance(f.error, StartupError)
    assert "NO_SUCH_PARAM" in str(f.error) and "vehicle 1" in str(f.error)
    assert not any(s["armed"] for s in f.status)
