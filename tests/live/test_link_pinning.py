"""udpin links: the vehicle's address is pinned at connect; a spoofer with its system id is
counted, reported and never answered; the address moves only after the vehicle was silent
longer than the timeout and the newcomer sent a heartbeat."""

from __future__ import annotations

import socket
import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.mavlink.link import VehicleLink
from sitl_mock.links import free_port_base

pytestmark = pytest.mark.network

SYSID = 2


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(s: socket.socket) -> int:
    n = 0
    while True:
        try:
            s.recvfrom(65536)
        except BlockingIOError:
            return n
        n += 1


def _poll_until(link: VehicleLink, cond: Any, limit: float = 5.0) -> None:
    deadline = time.monotonic() + limit
    while not cond():
        assert time.monotonic() < deadline
        link.poll()
        time.sleep(0.005)


def test_a_spoofer_never_gets_the_stream_and_a_silent_vehicle_can_move() -> None:
    port = free_port_base(1)
    events: list[tuple[str, dict[str, Any]]] = []
    link = VehicleLink(0, f"udpin:127.0.0.1:{port}", SYSID)
    link.pin_timeout = 0.3
    link.on_event = lambda kind, info: events.append((kind, info))
    vehicle, spoofer = _sock(), _sock()
    v = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    fake = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    hb = bytes(v.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(v))
    try:
        vehicle.sendto(hb, ("127.0.0.1", port))
        _poll_until(link, lambda: link.heartbeat is not None)
        assert link.pinned_address == f"127.0.0.1:{vehicle.getsockname()[1]}"
        # the spoofer: a heartbeat claiming LAND and a position 500 m away, with our system id
        for k in range(20):
            spoofer.sendto(bytes(fake.heartbeat_encode(2, 3, 0x81, 9, 4).pack(fake)), ("127.0.0.1", port))
            spoofer.sendto(bytes(fake.local_position_ned_encode(k, 500, 0, 0, 0, 0, 0).pack(fake)),
                           ("127.0.0.1", port))
            vehicle.sendto(hb, ("127.0.0.1", port))  # the vehicle keeps talking
        _poll_until(link, lambda: link.counters.spoofed >= 40)
        assert link.counters.spoofed == 40 and link.counters.foreign == 0
        assert link.local is None and link.heartbeat.custom_mode == 6 << 16  # nothing believed
        for _ in range(5):
            link.send_heartbeat()
            link.send_accel_setpoint(10, (0.0, 0.0, 1.0))
        time.sleep(0.05)
        assert _drain(spoofer) == 0 and _drain(vehicle) == 10
        assert [k for k, _ in events] == ["spoofed"]
        assert events[0][1]["address"] == f"127.0.0.1:{spoofer.getsockname()[1]}"
        # the vehicle silent longer than pin_timeout: a position alone does not move the pin ...
        time.sleep(0.4)
        pos = bytes(fake.local_position_ned_encode(99, 5, 0, 0, 0, 0, 0).pack(fake))
        spoofer.sendto(pos, ("127.0.0.1", port))
        _poll_until(link, lambda: link.counters.spoofed == 41)
        assert link.pinned_address == f"127.0.0.1:{vehicle.getsockname()[1]}"
        # ... a heartbeat does (a vehicle back on another port after its radio link restarted)
        spoofer.sendto(bytes(fake.heartbeat_encode(2, 12, 0x81, 6 << 16, 4).pack(fake)), ("127.0.0.1", port))
        _poll_until(link, lambda: link.pinned_address == f"127.0.0.1:{spoofer.getsockname()[1]}")
        assert events[-1][0] == "address_moved"
        link.send_heartbeat()
        time.sleep(0.05)
        assert _drain(spoofer) == 1 and _drain(vehicle) == 0
    finally:
        vehicle.close()
        spoofer.close()
        link.close()
