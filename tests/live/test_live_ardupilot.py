"""The ArduPilot path end to end: mock ArduCopter vehicles served over TCP as ArduPilot SITL
serves them (one TCP server per instance), then a mixed swarm (PX4 over UDP, ArduPilot over TCP)
flying one formation. Modes are read from the mock, guarantees from its ground truth.

ArduCopter needs GUIDED, arm, MAV_CMD_NAV_TAKEOFF and only then acceleration setpoints (it
ignores them while landed). Its take-off height (flight.takeoff_height, 2.5 m) does not conflict
with paper_flight's envelopes: the reference starts at Z = 3 m and rho0_z = 4 m, so the mission
starts at altitude with |e_z(0)| = 0.5 m; the missions below are paper_flight shortened to 14 s
of mission time (the 24 s settling is not reached, so "settled" is not judged here).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from live_harness import (
    AP_BRAKE,
    AP_GUIDED,
    AP_LOITER,
    PX4_HOLD,
    ProbeRunner,
    assert_guarantees,
    fly,
    loss_window,
    paper,
)
from pymavlink import mavutil

pytestmark = [pytest.mark.network, pytest.mark.slow]

DURATION = 14.0
STATUS_AT = 2.0  # mission time at which the mock's modes are sampled mid-flight


def _status(runner: ProbeRunner) -> list[dict]:
    return [runner.mock.vehicle_status(i) for i in range(runner.mission.vehicles.count)]  # type: ignore[attr-defined]


def _heartbeat_modes(tlog: Path) -> dict[int, list[int]]:
    """Each vehicle's custom_mode sequence (changes only) as its heartbeats said, from the log."""
    seq: dict[int, list[int]] = {}
    log = mavutil.mavlink_connection(str(tlog))
    while (msg := log.recv_match(type="HEARTBEAT")) is not None:
        src = msg.get_srcSystem()
        if src == 255:
            continue
        modes = seq.setdefault(src, [])
        if not modes or modes[-1] != msg.custom_mode:
            modes.append(msg.custom_mode)
    return seq


def test_ardupilot_over_tcp_guided_takeoff_accel_and_brake_hold(tmp_path: Path) -> None:
    mission = paper(duration=DURATION)
    n = mission.vehicles.count
    tlog = tmp_path / "ap.tlog"
    f = fly(mission, transport="tcp", mock={"autopilot": "ardupilot"}, hooks=[(STATUS_AT, _status)],
            tlog=tlog, linger=3.0)
    assert all(link.endpoint.startswith("tcp:127.0.0.1:") for link in f.runner.links)
    assert all(link.autopilot == "ardupilot" for link in f.runner.links)
    ready = [e for e in f.runner.events if e["kind"] == "ready"]
    assert [e["mode"] for e in ready] == ["GUIDED"] * n
    # take-off before the mission: every vehicle starts the mission at the take-off height
    traj = f.result.truth_trajectory
    z0 = traj.P[0, :, 2]
    assert np.all(z0 >= 0.9 * mission.flight.takeoff_height), z0
    # mid-flight, the mock: GUIDED, armed, taking our acceleration setpoints
    for i, s in enumerate(f.runner.hook_results[0]):
        assert s["custom_mode"] == AP_GUIDED and s["mode"] == "GUIDED" and s["armed"], (i, s)
        assert s["setpoints"].get("accepted", 0) > 0, (i, s["setpoints"])
    m = f.truth
    assert m["stop_reason"] == "mission complete" and m["vehicles_out"] == []
    assert_guarantees(m, settled=False)
    # every setpoint accepted; the mission's ticks all reached each vehicle
    for i, s in enumerate(f.status):
        assert set(s["setpoints"]) == {"accepted"}, (i, s["setpoints"])
        assert s["setpoints"]["accepted"] >= m["ticks"], (i, s["setpoints"], m["ticks"])
        # the end: BRAKE, which holds position and altitude (3 simulated s later: still
        # BRAKE, armed, at the same height; LOITER without RC would have descended)
        assert s["custom_mode"] == AP_BRAKE and s["armed"], (i, s)
    z_end = f.result.truth_trajectory.P[-1, :, 2]
    assert np.all(z_end > 1.0)
    z_after = f.extra["truth_after"].positions[:, 2]
    # (braking from the formation's climb overshoots a little: measured up to 0.55 m)
    assert np.all(np.abs(z_after - z_end) < 1.0) and np.all(z_after > 1.0), (z_end, z_after)
    modes = _heartbeat_modes(tlog)
    for sysid in range(1, n + 1):
        seq = modes[sysid]
        assert seq[-2:] == [AP_GUIDED, AP_BRAKE], (sysid, seq)
    kinds = [e["kind"] for e in f.runner.events if e["kind"] in ("stopped", "stop_failed")]
    assert kinds == ["stopped"] * n


MIXED = ["px4", "ardupilot", "px4", "ardupilot", "px4", "ardupilot"]


def test_mixed_px4_udp_and_ardupilot_tcp_fly_one_formation() -> None:
    mission = paper(duration=DURATION)
    transports = ["udp" if a == "px4" else "tcp" for a in MIXED]
    f = fly(mission, transport=transports, mock={"autopilot": MIXED}, hooks=[(STATUS_AT, _status)])
    links = f.runner.links
    assert [link.autopilot for link in links] == MIXED
    schemes = [link.endpoint.split(":")[0] for link in links]
    assert schemes == ["udpin" if t == "udp" else t for t in transports]
    for i, s in enumerate(f.runner.hook_results[0]):
        want = AP_GUIDED if MIXED[i] == "ardupilot" else 6 << 16  # GUIDED / OFFBOARD
        assert s["custom_mode"] == want and s["armed"], (i, s)
    m = f.truth
    assert m["stop_reason"] == "mission complete" and m["vehicles_out"] == []
    assert_guarantees(m, settled=False)
    for i, s in enumerate(f.status):
        assert s["custom_mode"] == (AP_BRAKE if MIXED[i] == "ardupilot" else PX4_HOLD), (i, s["mode"])
        assert s["armed"] and set(s["setpoints"]) == {"accepted"}, (i, s)


def test_dead_ardupilot_tcp_vehicle_is_lost_and_does_not_stall_the_others() -> None:
    """An ArduPilot vehicle whose autopilot dies closes its TCP link. pymavlink's reconnect used
    to sleep 6 s inside every read of that link, stalling the loop for the whole swarm; now the
    dead one is reported lost within telemetry_timeout (+ one tick) and the others fly on."""
    mission = paper(duration=8.0)
    dead = 1  # 0-based: vehicle 2
    timeout, h = mission.flight.telemetry_timeout, 1.0 / mission.flight.rate

    def kill(runner: ProbeRunner) -> float:
        runner.mock.kill(dead)  # type: ignore[attr-defined]
        return runner.mission_time(runner.mock.truth().t)  # type: ignore[attr-defined]

    f = fly(mission, transport="tcp", mock={"autopilot": "ardupilot"}, hooks=[(3.0, kill)])
    m = f.truth
    assert m["stop_reason"] == "mission complete"
    expected = round(mission.duration * mission.flight.rate) + 1
    assert m["ticks"] >= 0.8 * expected, (m["ticks"], m["missed_ticks"])  # the loop kept its rate
    out = m["vehicles_out"]
    assert [o["vehicle"] for o in out] == [dead + 1] and "telemetry lost" in out[0]["reason"]
    killed_at = f.runner.hook_results[0]
    assert out[0]["t"] <= loss_window((killed_at, killed_at), timeout, h)[1], (out[0]["t"], killed_at)
    others = [k + 1 for k in range(mission.vehicles.count) if k != dead]
    assert_guarantees(m, numbers=others, settled=False)
    for i, s in enumerate(f.status):
        if i != dead:
            assert s["custom_mode"] == AP_BRAKE and s["setpoints"]["accepted"] >= m["ticks"], (i, s)


def test_brake_hold_keeps_position_and_altitude() -> None:
    """The default ArduPilot hold (flight.hold = "position"): BRAKE, confirmed by ACK and
    heartbeat, and 5 simulated seconds later still BRAKE, armed, at its height (the test
    below: LOITER, without RC, descends)."""
    mission = paper(duration=4.0)
    f = fly(mission, transport="tcp", mock={"autopilot": "ardupilot"}, linger=5.0)
    for i, s in enumerate(f.status):
        assert s["custom_mode"] == AP_BRAKE and s["armed"], (i, s["mode"])
    kinds = [e["kind"] for e in f.runner.events if e["kind"] in ("stopped", "stop_failed")]
    assert kinds == ["stopped"] * mission.vehicles.count
    z_end = f.result.truth_trajectory.P[-1, :, 2]
    z_after = f.extra["truth_after"].positions[:, 2]
    assert np.all(np.abs(z_after - z_end) < 1.0) and np.all(z_after > 1.0), (z_end, z_after)
    xy = np.linalg.norm(f.extra["truth_after"].positions[:, :2] - f.result.truth_trajectory.P[-1, :, :2],
                        axis=1)
    assert np.all(xy < 3.0), xy  # braked to a stop near where the stop came


def test_loiter_hold_only_when_asked_and_it_descends_without_rc() -> None:
    """flight.hold = "loiter": BRAKE then LOITER, as asked. LOITER follows the pilot's throttle;
    without RC (the mock, like a vehicle with no transmitter) it descends: the reason the
    default hold is BRAKE, which the test above sees hold its altitude."""
    mission = paper(duration=4.0, hold="loiter")
    f = fly(mission, transport="tcp", mock={"autopilot": "ardupilot"}, linger=5.0)
    for i, s in enumerate(f.status):
        assert s["custom_mode"] == AP_LOITER, (i, s["mode"])
    z_end = f.result.truth_trajectory.P[-1, :, 2]
    z_after = f.extra["truth_after"].positions[:, 2]
    assert np.all(z_after < z_end - 0.5), (z_end, z_after)
