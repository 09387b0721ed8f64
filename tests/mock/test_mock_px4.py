"""PX4 behaviour on the wire, through a pymavlink ground station, judged in simulated time."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mock_gcs import (
    ACCEL_ONLY,
    ACCEL_YAW_RATE,
    POS_ONLY,
    POS_VEL,
    PX4_HOLD,
    PX4_OFFBOARD,
    VEL_ONLY,
    Gcs,
    offboard_airborne,
)
from pymavlink import mavutil

from gcs_ptpf.frames import enu_from_geodetic

pytestmark = pytest.mark.network

TEMPORARILY_REJECTED = 1
UNSUPPORTED = 3


def test_heartbeat_identifies_a_px4_quadrotor(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    hb = g.connect()
    assert (hb.type, hb.autopilot, hb.get_srcSystem(), hb.get_srcComponent()) == (2, 12, 1, 1)
    assert hb.custom_mode == PX4_HOLD and not hb.base_mode & 128
    assert hb.base_mode & 1  # custom mode enabled
    g.pump(3.0)
    times = [t for t, m in g.log if m.get_type() == "HEARTBEAT"]
    assert 3 <= len(times) <= 5  # 1 Hz
    lpn = g.received("LOCAL_POSITION_NED")
    assert 140 <= len(lpn) <= 160  # 50 Hz over 3 s
    # time_boot_ms is simulated time
    t, m = next((t, m) for t, m in reversed(g.log) if m.get_type() == "LOCAL_POSITION_NED")
    assert abs(m.time_boot_ms / 1000.0 - t) < 0.03


def test_acceleration_setpoints_integrate_exactly(make_swarm) -> None:
    """1 m/s^2 north for 2 s from rest: 2 m/s and 2 m, in telemetry and in ground truth."""
    s = make_swarm(1, spawn=[[10.0, -5.0, 0.0]])
    g = Gcs(s, 0)
    offboard_airborne(g)
    z0 = s.truth().positions[0, 2]
    assert z0 == pytest.approx(2.0, abs=1e-6)
    start = s.truth()
    x0 = start.positions[0, 1]  # north
    g.stream(2.0, acc=(1.0, 0.0, 0.0))
    end = s.truth()
    T = end.t - start.t
    assert abs(T - 2.0) < 1e-9
    assert end.velocities[0, 1] == pytest.approx(1.0 * T, rel=1e-6)
    assert end.positions[0, 1] - x0 == pytest.approx(0.5 * T * T, rel=1e-6)
    assert end.positions[0, 2] == pytest.approx(2.0, abs=1e-6)  # no vertical drift
    g.pump(0.05)
    # LOCAL_POSITION_NED, in the vehicle's own NED frame (origin = spawn), shows the same.
    samples = [m for m in g.received("LOCAL_POSITION_NED")
               if round(start.t * 1000) <= m.time_boot_ms <= round(end.t * 1000)]
    assert len(samples) >= 90
    for m in samples:
        dt = m.time_boot_ms / 1000.0 - start.t
        assert m.vx == pytest.approx(dt, abs=2e-3)
        assert m.x == pytest.approx(0.5 * dt * dt, abs=2e-3)
        assert m.z == pytest.approx(-2.0, abs=1e-4)
        assert m.y == pytest.approx(0.0, abs=1e-6)
    last = samples[-1]
    assert last.vx == pytest.approx(2.0, rel=0.02)
    assert last.x == pytest.approx(2.0, rel=0.03)


def test_offboard_needs_a_fresh_stream(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    g.connect()
    assert g.set_mode_px4(6).result == TEMPORARILY_REJECTED
    g.stream(0.5, acc=(0, 0, 0))
    ack = g.set_mode_px4(6)
    assert ack.result == 0
    hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_OFFBOARD, timeout=0.05, after=ack)
    assert hb.sim_t - ack.sim_t < 0.05  # sent at once on the change, not at the next 1 Hz tick
    assert g.set_mode_px4(4, 3).result == 0  # Hold
    g.pump(1.2)  # stream now older than COM_OF_LOSS_T = 1 s
    assert g.set_mode_px4(6).result == TEMPORARILY_REJECTED
    assert s.vehicle(0).mode == "HOLD"


def test_offboard_loss_triggers_hold_and_the_vehicle_stops(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    offboard_airborne(g)
    g.stream(1.0, acc=(1.0, 0, 0))  # 1 m/s north
    g.stream(0.2, acc=(0, 0, 0))  # coast
    last_sp = s.sim_time - s.vehicle(0).setpoint_age  # when the last setpoint arrived
    v_before = s.truth().velocities[0, 1]
    assert v_before == pytest.approx(1.0, rel=1e-6)
    hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_HOLD, timeout=3.0)
    com_of_loss_t = 1.0
    # Hold within COM_OF_LOSS_T (+ one supervisor tick), reported by a heartbeat sent at once
    assert com_of_loss_t <= hb.sim_t - last_sp <= com_of_loss_t + 0.05
    assert hb.sim_t - last_sp <= com_of_loss_t + 1.0  # the acceptance bound: + one heartbeat
    assert s.vehicle(0).failsafes == 1
    g.pump(1.0)
    tr = s.truth()
    assert np.linalg.norm(tr.velocities[0]) < 0.02
    held = tr.positions[0].copy()
    # braking at a_max = 10 m/s^2 from 1 m/s takes 0.1 s and 0.05 m
    x_at_loss = 1.0 / 2 + 1.0 * (0.2 + com_of_loss_t)  # from the start of the 1 m/s^2 phase
    g.pump(2.0)
    assert np.linalg.norm(s.truth().positions[0] - held) < 0.02  # holds the position
    lpn = g.received("LOCAL_POSITION_NED")[-1]
    assert math.hypot(lpn.vx, lpn.vy) < 0.02
    assert lpn.x == pytest.approx(x_at_loss + 0.05, abs=0.03)
    # failsafe is latched: a fresh stream does not return to OFFBOARD by itself
    g.stream(0.5, acc=(0, 0, 0))
    assert s.vehicle(0).mode == "HOLD"
    assert g.set_mode_px4(6).result == 0


def test_failsafe_land_after_com_fail_act_t(make_swarm) -> None:
    s = make_swarm(1, params={"COM_OBL_RC_ACT": 4, "COM_FAIL_ACT_T": 2.0})
    g = Gcs(s, 0)
    offboard_airborne(g)
    last_sp = s.sim_time - s.vehicle(0).setpoint_age
    g.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_HOLD, timeout=2.0)
    land = g.wait("HEARTBEAT", lambda m: m.custom_mode == (4 << 16 | 6 << 24), timeout=4.0)
    assert land.sim_t - last_sp == pytest.approx(1.0 + 2.0, abs=0.05)
    g.pump(1.0)
    assert s.truth().velocities[0, 2] == pytest.approx(-0.7, abs=0.02)  # MPC_LAND_SPEED


def test_arming_and_disarming_rules(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    offboard_airborne(g, climb=3.0)
    assert g.command(400, 0).result == TEMPORARILY_REJECTED  # not landed
    assert s.vehicle(0).armed
    assert g.command(400, 0, 21196, target_system=9).result == 4  # wrong target: FAILED
    ack = g.command(400, 0, 21196)
    hb = g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=0.05, after=ack)
    assert hb.sim_t - ack.sim_t < 0.02
    g.pump(1.0)  # free fall from 3 m takes sqrt(2*3/9.81) = 0.78 s
    assert s.truth().positions[0, 2] == 0.0
    # unsupported arm parameter
    assert g.command(400, 3).result == UNSUPPORTED
    # arming is refused in LAND
    assert g.command(21).result == 0
    assert g.arm().result == TEMPORARILY_REJECTED


def test_takeoff_hold_land_and_auto_disarm(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    g.connect()
    assert g.arm().result == 0
    ack = g.command(22, math.nan, 0, 0, math.nan, math.nan, math.nan, math.nan)
    assert ack.result == 0
    assert s.vehicle(0).mode == "TAKEOFF"
    climb: list[float] = []
    g.pump(1.0, each=lambda: climb.append(s.truth().velocities[0, 2]))
    assert s.vehicle(0).landed_state == 3  # MAV_LANDED_STATE_TAKEOFF
    assert 1.3 < max(climb) <= 1.5 + 1e-6  # limited to MPC_TKO_SPEED
    g.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_HOLD, timeout=5.0)
    g.pump(2.0)
    assert s.truth().positions[0, 2] == pytest.approx(2.5, abs=0.05)  # MIS_TAKEOFF_ALT
    ext = g.wait("EXTENDED_SYS_STATE", timeout=1.5)
    assert ext.landed_state == 2  # in air
    assert g.command(21).result == 0  # NAV_LAND
    g.pump(1.5)
    assert s.truth().velocities[0, 2] == pytest.approx(-0.7, abs=0.02)
    touchdown = None
    while touchdown is None:
        g.pump(0.01)
        if s.truth().positions[0, 2] == 0.0:
            touchdown = s.sim_time
    disarm = g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=4.0)
    assert disarm.sim_t - touchdown == pytest.approx(2.0, abs=0.05)  # COM_DISARM_LAND


def test_preflight_auto_disarm_with_parameter_set_over_mavlink(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    g.connect()
    g.conn.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", 3.0,
                              mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
    pv = g.wait("PARAM_VALUE", lambda m: m.param_id == "COM_DISARM_PRFLT", timeout=1.0)
    assert pv.param_value == 3.0
    ack = g.arm()
    assert ack.result == 0
    disarm = g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=5.0, after=ack)
    assert disarm.sim_t - ack.sim_t == pytest.approx(3.0, abs=0.05)


def test_velocity_position_and_mixed_setpoints(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    offboard_airborne(g)
    g.stream(4.0, mask=VEL_ONLY, vel=(1.0, -0.5, 0.0))
    v = s.truth().velocities[0]
    assert (v[1], v[0], v[2]) == pytest.approx((1.0, -0.5, 0.0), abs=0.01)  # ENU vs NED
    g.stream(15.0, mask=POS_ONLY, pos=(3.0, 4.0, -5.0))
    x, y, z = s.vehicle(0).local_position
    assert (x, y, z) == pytest.approx((3.0, 4.0, -5.0), abs=0.05)
    g.stream(2.0, mask=POS_VEL, pos=(3.0, 4.0, -5.0), vel=(0.0, 0.0, 0.0))
    assert np.linalg.norm(s.truth().velocities[0]) < 0.02
    assert s.vehicle(0).setpoints_refused == 0
    pt = g.wait("POSITION_TARGET_LOCAL_NED", timeout=0.5)
    assert pt.type_mask == POS_VEL and (pt.x, pt.y, pt.z) == (3.0, 4.0, -5.0)


def test_yaw_and_body_frame_setpoints(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    offboard_airborne(g)
    # hold heading east (yaw = pi/2) with an acceleration-and-yaw setpoint (bit 1024 clear)
    g.stream(3.0, mask=ACCEL_ONLY & ~1024, acc=(0, 0, 0), yaw=math.pi / 2)
    att = g.wait("ATTITUDE", timeout=0.2)
    assert att.yaw == pytest.approx(math.pi / 2, abs=0.02)
    # BODY_NED (8): forward = east now
    q0 = s.truth().velocities[0].copy()
    g.stream(1.0, frame=8, mask=ACCEL_YAW_RATE, acc=(1.0, 0, 0), yaw=0.0, yaw_rate=0.0)
    dq = s.truth().velocities[0] - q0
    assert (dq[0], dq[1]) == pytest.approx((1.0, 0.0), abs=0.02)  # ENU east


def test_refused_and_ignored_setpoints_are_counted_and_harmless(make_swarm) -> None:
    s = make_swarm(2)
    g = Gcs(s, 0)
    offboard_airborne(g)
    before = s.truth()
    nan = math.nan
    g.setpoint(frame=4, acc=(5.0, 0, 0))  # MAV_FRAME_LOCAL_ENU: PX4 refuses
    g.setpoint(mask=ACCEL_ONLY | 512, acc=(5.0, 0, 0))  # force setpoint
    g.setpoint(acc=(nan, 0, 0))  # NaN in a used field
    g.setpoint(acc=(1e9, 0, 0))  # huge
    g.setpoint(mask=0x0FFF)  # nothing used
    g.setpoint(acc=(5.0, 0, 0), target_system=2)  # for the other vehicle
    g.setpoint(mask=ACCEL_ONLY, pos=(nan, nan, nan), acc=(0, 0, 0))  # NaN only where ignored
    g.pump(0.5)
    counts = s.vehicle(0).setpoints
    for k in ("bad_frame", "force", "nan", "huge", "empty", "other_target"):
        assert counts.get(k) == 1, (k, counts)
    after = s.truth()
    assert np.allclose(after.velocities[0], before.velocities[0], atol=1e-9)
    assert s.vehicle(0).mode == "OFFBOARD"
    assert not s.vehicle(1).armed and s.vehicle(1).setpoints == {}


def test_protocol_commands_requests_intervals_timesync(make_swarm) -> None:
    s = make_swarm(1)
    g = Gcs(s, 0)
    g.connect()
    assert g.command(31000).result == UNSUPPORTED  # MAV_CMD_USER_1: not implemented
    av = g.request(148, "AUTOPILOT_VERSION")
    assert av.capabilities & 16  # PARAM_ENCODE_BYTEWISE, as PX4
    assert (av.flight_sw_version >> 24) == 1
    assert g.command(512, 9999).result == UNSUPPORTED
    home = g.request(242, "HOME_POSITION")
    assert (home.x, home.y, home.z) == (0.0, 0.0, 0.0)
    # LOCAL_POSITION_NED at 10 Hz, then off, then back to the default 50 Hz
    assert g.command(511, 32, 100_000).result == 0
    g.pump(0.2)
    n0 = len(g.received("LOCAL_POSITION_NED"))
    g.pump(2.0)
    assert len(g.received("LOCAL_POSITION_NED")) - n0 == pytest.approx(20, abs=1)
    assert g.command(511, 32, -1).result == 0
    n1 = len(g.received("LOCAL_POSITION_NED"))
    g.pump(1.0)
    assert len(g.received("LOCAL_POSITION_NED")) == n1
    assert g.command(511, 32, 0).result == 0
    g.pump(1.0)
    assert len(g.received("LOCAL_POSITION_NED")) - n1 == pytest.approx(50, abs=1)
    assert g.command(511, 9999, 1000).result == UNSUPPORTED
    # TIMESYNC: tc1 is the vehicle's clock (simulated ns since boot), ts1 mirrored
    t_req = s.sim_time
    g.conn.mav.timesync_send(0, 123456789)
    ts = g.wait("TIMESYNC", timeout=0.1)
    assert ts.ts1 == 123456789 and ts.tc1 / 1e9 == pytest.approx(t_req, abs=0.011)
    # a command for another system id is refused, as PX4 does
    assert g.command(400, 1, target_system=42).result == 4
    assert not s.vehicle(0).armed


def test_parameter_protocol(make_swarm) -> None:
    s = make_swarm(1, sysids=[7])
    g = Gcs(s, 0)
    g.connect()
    g.conn.mav.param_request_list_send(7, 1)
    g.pump(0.2)
    values = {m.param_id: m for m in g.received("PARAM_VALUE")}
    n = next(iter(values.values())).param_count
    assert len(values) == n >= 10
    assert {"MAV_SYS_ID", "COM_OF_LOSS_T", "COM_OBL_RC_ACT"} <= set(values)
    import struct

    sysid = struct.unpack("<i", struct.pack("<f", values["MAV_SYS_ID"].param_value))[0]
    assert sysid == 7  # int32 sent bytewise
    g.conn.mav.param_request_read_send(7, 1, b"COM_OF_LOSS_T", -1)
    pv = g.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T", timeout=0.2)
    assert pv.param_value == 1.0
    g.conn.mav.param_set_send(7, 1, b"COM_OF_LOSS_T", 0.5, 9)
    g.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T" and m.param_value == 0.5,
           timeout=0.2)
    # the new timeout is used: OFFBOARD lost after 0.5 s
    offboard_airborne(g)
    last = s.sim_time - s.vehicle(0).setpoint_age
    hb = g.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_HOLD, timeout=2.0)
    assert hb.sim_t - last == pytest.approx(0.5, abs=0.05)


def test_telemetry_contents(make_swarm) -> None:
    s = make_swarm(1, spawn=[[30.0, 40.0, 0.0]])
    g = Gcs(s, 0)
    offboard_airborne(g)
    g.stream(1.0, acc=(1.0, 0, 0))
    g.stream(0.25, acc=(0, 0, 0))
    tr = s.truth()
    v = s.vehicle(0)
    gp = g.received("GLOBAL_POSITION_INT")[-1]
    enu = enu_from_geodetic(gp.lat * 1e-7, gp.lon * 1e-7, gp.alt * 1e-3, s.origin)
    assert np.allclose(enu, tr.positions[0], atol=0.3)  # 5 Hz stream, moving at 1 m/s
    assert gp.relative_alt == pytest.approx(2000, abs=5)
    assert gp.vx == pytest.approx(100, abs=2)  # cm/s north
    o = g.request(49, "GPS_GLOBAL_ORIGIN")
    assert (o.latitude, o.longitude, o.altitude) == v.origin.to_mavlink()
    spawn_enu = enu_from_geodetic(o.latitude * 1e-7, o.longitude * 1e-7, o.altitude * 1e-3,
                                  s.origin)
    assert np.allclose(spawn_enu, [30.0, 40.0, 0.0], atol=0.02)
    att = g.received("ATTITUDE")[-1]
    assert att.pitch == pytest.approx(0.0, abs=1e-6)  # coasting: level
    sys = g.wait("SYS_STATUS", timeout=1.5)
    prearm = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert sys.onboard_control_sensors_health & prearm and sys.onboard_control_sensors_health & 32
    pt = g.wait("POSITION_TARGET_LOCAL_NED", timeout=0.5)
    assert pt.type_mask == ACCEL_ONLY and pt.afx == 0.0
    g.stream(0.3, acc=(1.0, 0, 0))
    att = g.wait("ATTITUDE", timeout=0.2)
    assert att.pitch == pytest.approx(-math.atan2(1.0, 9.80665), abs=1e-4)  # nose down


def test_six_vehicles_own_ports_ids_and_origins(make_swarm) -> None:
    spawn = np.array([[5.0 * i, 2.0 * i * i, 0.0] for i in range(6)])
    s = make_swarm(6, spawn=spawn)
    gcs = [Gcs(s, i) for i in range(6)]
    hbs = [g.connect() for g in gcs]
    ports = {s.listen_port(i) for i in range(6)} | {s.send_port(i) for i in range(6)}
    assert len(ports) == 12
    assert [hb.get_srcSystem() for hb in hbs] == [1, 2, 3, 4, 5, 6]
    origins = []
    for i, g in enumerate(gcs):
        o = g.request(49, "GPS_GLOBAL_ORIGIN")
        assert o.get_srcSystem() == i + 1
        origins.append(enu_from_geodetic(o.latitude * 1e-7, o.longitude * 1e-7,
                                         o.altitude * 1e-3, s.origin))
        lpn = g.received("LOCAL_POSITION_NED")[-1]
        assert (lpn.x, lpn.y, lpn.z) == (0.0, 0.0, 0.0)  # each at its own origin
    assert np.allclose(np.array(origins), spawn, atol=0.02)
    assert len({tuple(np.round(o, 3)) for o in origins}) == 6
    # commanding vehicle 3 moves only vehicle 3
    offboard_airborne(gcs[3])
    for g in gcs:
        g.drain()
    armed = [s.vehicle(i).armed for i in range(6)]
    assert armed == [False, False, False, True, False, False]
    z = s.truth().positions[:, 2]
    assert z[3] == pytest.approx(2.0) and np.all(np.delete(z, 3) == 0.0)
    # each client only ever heard its own vehicle
    for i, g in enumerate(gcs):
        assert {m.get_srcSystem() for _, m in g.log} == {i + 1}


def test_bind_another_loopback_address(make_swarm) -> None:
    """--bind 127.0.0.2: the vehicle listens there and sends from there to 127.0.0.1."""
    s = make_swarm(1, bind="127.0.0.2")
    g = Gcs(s, 0)
    hb = g.connect()
    assert hb.get_srcSystem() == 1
    assert {a[0] for a in g.conn.clients} == {"127.0.0.2"}  # udpin learned its address
    assert g.arm().result == 0
