"""A field job's sprayers switched live: DO_SET_SERVO on when a vehicle is over the field and up,
off when it leaves it and at the end, judged from the two-way .tlog over loopback."""

from __future__ import annotations

from pathlib import Path

import pytest
from live_harness import fly, paper_dict
from pymavlink import mavutil

from gcs_ptpf.mission import parse_mission

pytestmark = pytest.mark.network


def test_sprayers_on_over_the_field_and_off_at_the_end(tmp_path: Path) -> None:
    d = paper_dict()
    d["mission"]["duration"] = 4.0
    d["vehicles"]["count"] = 2
    # the field: everything north of y = -100 (every vehicle is over it once above 1 m)
    d["spray"] = {"swath_m": 4.0, "min_height": 1.0, "channel": 10, "pwm_on": 1800, "pwm_off": 1000,
                  "area": [{"exterior": [[-100.0, -100.0], [100.0, -100.0], [100.0, 100.0],
                                         [-100.0, 100.0]]}]}
    tlog = tmp_path / "run.tlog"
    f = fly(parse_mission(d, "spray"), tlog=tlog)
    assert f.result is not None
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    pwm: dict[int, list[int]] = {1: [], 2: []}
    while (m := conn.recv_match(type="COMMAND_LONG")) is not None:
        if m.command == 183:
            assert m.param1 == 10
            pwm[m.target_system].append(int(m.param2))
    for sysid, seq in pwm.items():
        # off on the ground at the start, on once airborne over the field, off at the stop
        assert seq[0] == 1000 and 1800 in seq and seq[-1] == 1000, (sysid, seq)


def test_replay_of_a_field_job_measures_its_coverage(tmp_path: Path) -> None:
    """The flight's own log, replayed against its mission, gives the coverage keys."""
    from gcs_ptpf.field.report import add_field_outputs
    from gcs_ptpf.replay import _sidecar, replay
    from gcs_ptpf.tlog import read_tlog

    d = paper_dict()
    d["mission"]["duration"] = 4.0
    d["vehicles"]["count"] = 2
    d["spray"] = {"swath_m": 4.0, "min_height": 1.0,
                  "area": [{"exterior": [[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]]}]}
    mission = parse_mission(d, "spray")
    tlog = tmp_path / "run.tlog"
    f = fly(mission, tlog=tlog)
    assert f.result is not None
    side = _sidecar(tlog)
    res = replay(read_tlog(tlog, gcs_sysids=(mission.flight.gcs_system_id,)), mission, side)
    add_field_outputs(mission, res.metrics, res.trajectory, tmp_path, figures=False)
    m = res.metrics
    for key in ("coverage", "overlap", "off_field_m2", "largest_gap_m2"):
        assert key in m, key
    # 2 vehicles x 4 m swath over ~3 s of climb and assembly: some of a 1 ha field, not all
    assert 0 < m["coverage"] < 0.2
