"""The ArduCopter dialect: GUIDED, takeoff before setpoints, GUID_TIMEOUT, TCP like SITL."""

from __future__ import annotations

import pytest
from mock_gcs import ACCEL_ONLY, Gcs
from pymavlink import mavutil

pytestmark = pytest.mark.network

GUIDED, LOITER, LAND, AUTO = 4, 5, 9, 3
FAILED = 4


def set_mode_msg(g: Gcs, number: int):
    mark = len(g.log)
    g.conn.mav.set_mode_send(g.target, 1, number)
    return g.wait("COMMAND_ACK", lambda m: m.command == 11, timeout=1.0, after=mark)


def guided_airborne(g: Gcs, alt: float = 3.0) -> None:
    g.connect()
    ack = set_mode_msg(g, GUIDED)
    assert ack.result == 0
    g.wait("HEARTBEAT", lambda m: m.custom_mode == GUIDED, timeout=0.05, after=ack)
    assert g.arm().result == 0
    assert g.command(22, 0, 0, 0, 0, 0, 0, alt).result == 0
    g.pump(4.0)


def test_ardupilot_identity_and_modes(make_swarm) -> None:
    s = make_swarm(2, autopilot=["px4", "ardupilot"])
    g = Gcs(s, 1)
    hb = g.connect()
    assert (hb.autopilot, hb.type, hb.custom_mode, hb.get_srcSystem()) == (3, 2, 0, 2)
    assert set_mode_msg(g, AUTO).result == FAILED  # no mission: mode change refused
    assert g.command(176, 1, LOITER).result == 0  # DO_SET_MODE, param2 = mode number
    g.pump(0.05)
    assert g.received("HEARTBEAT")[-1].custom_mode == LOITER
    assert g.command(176, 1, 99).result == FAILED
    av = g.request(148, "AUTOPILOT_VERSION")
    assert av.capabilities & mavutil.mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    g.conn.mav.param_request_read_send(2, 1, b"SYSID_THISMAV", -1)
    pv = g.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV", timeout=0.2)
    assert pv.param_value == 2.0  # C-cast, not bytewise
    assert g.command(20).result == 0  # RTL
    assert g.arm().result == FAILED  # not armable in RTL


def test_setpoints_only_in_guided_and_only_in_the_air(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot")
    g = Gcs(s, 0)
    g.connect()
    g.stream(0.5, acc=(0, 0, -3.0))
    assert s.vehicle(0).setpoints.get("wrong_mode") == 25  # STABILIZE: silently ignored
    assert not g.received("COMMAND_ACK")
    assert set_mode_msg(g, GUIDED).result == 0
    assert g.arm().result == 0
    g.stream(0.5, acc=(0, 0, -3.0))  # armed but landed: ignored
    assert s.vehicle(0).setpoints.get("landed") == 25
    assert s.truth().positions[0, 2] == 0.0
    assert g.command(22, 0, 0, 0, 0, 0, 0, 3.0).result == 0  # takeoff to 3 m
    g.pump(4.0)
    assert s.truth().positions[0, 2] == pytest.approx(3.0, abs=0.05)
    assert s.vehicle(0).mode == "GUIDED"  # takeoff does not leave GUIDED
    assert g.command(22, 0, 0, 0, 0, 0, 0, 5.0).result == FAILED  # already flying


def test_guided_acceleration_then_guid_timeout_brakes(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot")
    g = Gcs(s, 0)
    guided_airborne(g)
    start = s.truth()
    g.stream(2.0, acc=(1.0, 0, 0))
    end = s.truth()
    assert end.velocities[0, 1] - start.velocities[0, 1] == pytest.approx(2.0, abs=0.02)
    last = s.sim_time - s.vehicle(0).setpoint_age
    # the last target (1 m/s^2) is kept for GUID_TIMEOUT = 3 s, then zeroed: brake and hold
    g.pump(2.9 - (s.sim_time - last))
    assert s.truth().velocities[0, 1] == pytest.approx(2.0 + 2.9, abs=0.05)
    g.pump(1.5)
    assert abs(s.truth().velocities[0, 1]) < 0.02
    assert s.vehicle(0).mode == "GUIDED"
    pt = g.wait("POSITION_TARGET_LOCAL_NED", timeout=0.5)  # ArduPilot echoes in GUIDED
    assert pt is not None


def test_unsupported_mask_stops_the_vehicle(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot")
    g = Gcs(s, 0)
    guided_airborne(g)
    g.stream(1.0, acc=(1.0, 0, 0))
    # position + acceleration without velocity is not a combination ArduCopter uses
    g.stream(1.0, mask=ACCEL_ONLY & ~0b111, pos=(50, 0, -3), acc=(1.0, 0, 0))
    assert s.vehicle(0).setpoints.get("unsupported_mask") == 50
    assert abs(s.truth().velocities[0, 1]) < 0.02  # braked and holds


def test_land_disarms_on_touchdown_and_stays_in_land(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot")
    g = Gcs(s, 0)
    guided_airborne(g, alt=2.0)
    assert g.command(176, 1, LAND).result == 0
    g.pump(1.0)
    assert s.truth().velocities[0, 2] == pytest.approx(-0.5, abs=0.02)  # LAND_SPEED 50 cm/s
    disarm = g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=6.0)
    assert disarm.custom_mode == LAND
    assert s.truth().positions[0, 2] == 0.0


def test_tcp_transport_like_ardupilot_sitl(make_swarm) -> None:
    s = make_swarm(2, autopilot="ardupilot", transport="tcp")
    assert s.tcp_port(1) - s.tcp_port(0) == 10  # 5760 + 10 i, as SITL instances
    g = Gcs(s, 1, tcp=True)
    hb = g.wait("HEARTBEAT", timeout=2.0)
    assert hb.get_srcSystem() == 2 and hb.autopilot == 3
    assert g.command(176, 1, GUIDED).result == 0
    assert g.arm().result == 0
    assert g.command(22, 0, 0, 0, 0, 0, 0, 2.0).result == 0
    g.pump(3.0)
    assert s.truth().positions[1, 2] == pytest.approx(2.0, abs=0.05)
    g.stream(1.0, acc=(0, 1.0, 0))  # east
    assert s.truth().velocities[1, 0] == pytest.approx(1.0, abs=0.03)
    g.close()
    s.advance(0.1)  # the server drops the closed client and carries on
    g2 = Gcs(s, 1, tcp=True)
    assert g2.wait("HEARTBEAT", timeout=2.0).base_mode & 128
