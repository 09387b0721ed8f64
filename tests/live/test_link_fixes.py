"""Small correctness fixes: frames of message ids the dialect does not know are counted by their
own header's system id; ADSB_VEHICLE reports read as PX4/ArduPilot read them (flags, altitude
type, ver_velocity positive up), stale ones dropped; an unknown autopilot refused by name."""

from __future__ import annotations

import socket
import struct
import time
from typing import Any

import numpy as np
import pytest
from live_harness import paper
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.crc import crc16
from gcs_ptpf.errors import StartupError
from gcs_ptpf.frames import enu_from_geodetic
from gcs_ptpf.live.runner import ADSB_BARO_MARGIN, LiveRunner, RunOptions, adsb_obstacle
from gcs_ptpf.mavlink.link import VehicleLink
from sitl_mock.links import free_port_base

pytestmark = pytest.mark.network

SYSID = 1


def _unknown_frame(msgid: int, sysid: int, seq: int) -> bytes:
    payload = b"\x01\x02\x03\x04"
    body = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, 1, msgid & 0xFFFF, msgid >> 16)
    body += payload
    return body + struct.pack("<H", crc16(body[1:], 0))


def _send(port: int, datagrams: list[bytes], tx: socket.socket | None = None) -> None:
    s = tx or socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for d in datagrams:
            s.sendto(d, ("127.0.0.1", port))
    finally:
        if tx is None:
            s.close()


def _poll(link: VehicleLink, cond: Any) -> None:
    deadline = time.monotonic() + 5.0
    while not cond():
        assert time.monotonic() < deadline
        link.poll()
        time.sleep(0.005)


def test_px4_messages_unknown_to_the_dialect_are_ours_not_foreign() -> None:
    """PX4 v1.14 sends ids 8, 380, 410, 411 that ardupilotmega does not know: pymavlink gives
    them system id 0; the frame's header says whose they are."""
    port = free_port_base(1)
    link = VehicleLink(0, f"udpin:127.0.0.1:{port}", SYSID)
    try:
        frames = [_unknown_frame(m, SYSID, k) for k, m in enumerate((8, 380, 410, 411))]
        frames.append(_unknown_frame(380, 42, 9))  # the same from another system: foreign
        _send(port, frames)
        _poll(link, lambda: link.counters.received + link.counters.foreign >= 5)
        assert link.counters.received == 4 and link.counters.foreign == 1, link.counters
        assert link.counters.seq_gaps == 0
    finally:
        link.close()


# --- ADSB_VEHICLE ----------------------------------------------------------------------------

VALID = 1 | 2 | 4 | 8 | 128  # coords, altitude, heading, velocity, vertical velocity


def _adsb(icao: int = 0xABCDEF, *, lat: float = 47.3980, lon: float = 8.5460, alt_m: float = 498.0,
          alt_type: int = 1, heading_deg: float = 90.0, hor: float = 10.0, ver: float = 2.0,
          flags: int = VALID, tslc: int = 0) -> Any:
    return mavlink2.MAVLink_adsb_vehicle_message(
        icao, int(lat * 1e7), int(lon * 1e7), alt_type, int(alt_m * 1000), int(heading_deg * 100),
        int(hor * 100), int(ver * 100), b"TEST", 0, tslc, flags, 0)


def test_adsb_report_read_as_the_autopilots_read_it() -> None:
    origin = paper().origin
    p, v, r = adsb_obstacle(_adsb(), origin, 5.0)  # type: ignore[misc]
    want = enu_from_geodetic(47.3980, 8.5460, 498.0, origin)
    assert np.allclose(p, want, atol=1e-6)
    assert v == pytest.approx([10.0, 0.0, 2.0], abs=1e-9)  # east at 10 m/s, climbing 2 m/s (up)
    assert r == 5.0
    # a QNH pressure altitude: placed, with the baro margin on its radius
    assert adsb_obstacle(_adsb(alt_type=0), origin, 5.0)[2] == 5.0 + ADSB_BARO_MARGIN  # type: ignore[index]
    # no valid coordinates, or no valid altitude: not an obstacle
    assert adsb_obstacle(_adsb(flags=VALID & ~1), origin, 5.0) is None
    assert adsb_obstacle(_adsb(flags=VALID & ~2), origin, 5.0) is None
    # heading or horizontal velocity not valid: no horizontal velocity; vertical not valid: 0
    assert adsb_obstacle(_adsb(flags=VALID & ~4), origin, 5.0)[1] == [0.0, 0.0, 2.0]  # type: ignore[index]
    assert adsb_obstacle(_adsb(flags=VALID & ~8), origin, 5.0)[1] == [0.0, 0.0, 2.0]  # type: ignore[index]
    assert adsb_obstacle(_adsb(flags=VALID & ~128), origin, 5.0)[1][2] == 0.0  # type: ignore[index]
    # heading north, descending
    _p, v, _r = adsb_obstacle(_adsb(heading_deg=0.0, ver=-3.0), origin, 5.0)  # type: ignore[misc]
    assert v == pytest.approx([0.0, 10.0, -3.0], abs=1e-9)
    # garbage: never raises
    assert adsb_obstacle(_adsb(lat=95.0), origin, 5.0) is None


def test_adsb_reports_over_a_link_become_obstacles_and_stale_ones_are_dropped() -> None:
    mission = paper(duration=5.0, adsb_obstacles=True, adsb_timeout=0.3)
    n = mission.vehicles.count
    base = free_port_base(n)
    links = [VehicleLink(i, f"udpin:127.0.0.1:{base + i}", i + 1) for i in range(n)]
    v = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        runner = LiveRunner(mission, links, RunOptions(install_signal_handlers=False))
        fresh = bytes(_adsb(0x111).pack(v))
        old = bytes(_adsb(0x222, tslc=5).pack(v))  # its own report says: last heard 5 s ago
        invalid = bytes(_adsb(0x333, flags=0).pack(v))
        _send(base, [fresh, old, invalid])
        _poll(links[0], lambda: len(links[0].adsb) == 3)
        obs = runner._with_adsb(None, 0.0)
        assert obs is not None and obs.count == 1  # only the fresh, valid one
        assert obs.velocity[0].tolist() == pytest.approx([10.0, 0.0, 2.0])
        assert 0x222 not in links[0].adsb  # dropped for good, not kept
        time.sleep(0.35)
        assert runner._with_adsb(None, 0.0) is None and not links[0].adsb  # gone stale
    finally:
        for link in links:
            link.close()


# --- unknown autopilot -----------------------------------------------------------------------


def test_unknown_autopilot_is_refused_by_name() -> None:
    mission = paper(duration=2.0)
    n = mission.vehicles.count
    base = free_port_base(n)
    links = [VehicleLink(i, f"udpin:127.0.0.1:{base + i}", i + 1) for i in range(n)]
    try:
        for i in range(n):
            mv = mavlink2.MAVLink(None, srcSystem=i + 1, srcComponent=1)
            ap = 0 if i == 2 else 12  # vehicle 3: MAV_AUTOPILOT_GENERIC
            _send(base + i, [bytes(mv.heartbeat_encode(2, ap, 0x81, 0, 4).pack(mv))])
        runner = LiveRunner(mission, links, RunOptions(install_signal_handlers=False))
        with pytest.raises(StartupError) as exc:
            runner.connect()
        msg = str(exc.value)
        assert "vehicle 3" in msg and "MAV_AUTOPILOT_GENERIC (0)" in msg, msg
        assert "vehicle 1" not in msg
    finally:
        for link in links:
            link.close()


# --- flight.ready_timeout --------------------------------------------------------------------


def _feeder(base: int, n: int, origin_late: float, stop: Any) -> None:
    """Every vehicle streams LOCAL_POSITION_NED; all but vehicle 2 have an EKF origin at once,
    vehicle 2 only after ``origin_late`` s (an ArduCopter EKF still converging)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    mavs = [mavlink2.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(n)]
    spawn = paper().vehicles.spawn
    t0 = time.monotonic()
    try:
        while not stop.is_set():
            t = time.monotonic() - t0
            for i, (s_, mv) in enumerate(zip(socks, mavs, strict=True)):
                e, nn, _u = spawn[i]
                s_.sendto(bytes(mv.local_position_ned_encode(int(t * 1000), 0, 0, 0, 0, 0, 0).pack(mv)),
                          ("127.0.0.1", base + i))
                if i != 1 or t >= origin_late:
                    lat, lon, alt = 47.397742 + nn / 111_111.0, 8.545594 + e / 75_000.0, 488_000
                    og = mv.gps_global_origin_encode(int(lat * 1e7), int(lon * 1e7), alt)
                    s_.sendto(bytes(og.pack(mv)), ("127.0.0.1", base + i))
            time.sleep(0.05)
    finally:
        for s_ in socks:
            s_.close()


@pytest.mark.parametrize("late", [1.5, 30.0])
def test_ready_timeout_waits_for_a_slow_ekf_and_says_so(late: float, caplog: Any,
                                                       monkeypatch: Any) -> None:
    import threading

    import gcs_ptpf.live.runner as runner_mod

    monkeypatch.setattr(runner_mod, "PROGRESS_EVERY", 0.5)
    mission = paper(duration=2.0, ready_timeout=3.0)
    n = mission.vehicles.count
    base = free_port_base(n)
    links = [VehicleLink(i, f"udpin:127.0.0.1:{base + i}", i + 1) for i in range(n)]
    stop = threading.Event()
    feeder = threading.Thread(target=_feeder, args=(base, n, late, stop), daemon=True)
    feeder.start()
    caplog.set_level("WARNING", logger="gcs_ptpf.live")
    try:
        runner = LiveRunner(mission, links, RunOptions(install_signal_handlers=False))
        if late < 3.0:  # the origin comes after 1.5 s: waited for (a fixed 1 s would have failed)
            runner.localise()
            assert runner.frames is not None
        else:
            with pytest.raises(StartupError) as exc:
                runner.localise()
            msg = str(exc.value)
            assert "flight.ready_timeout" in msg and "vehicle 2: no GPS_GLOBAL_ORIGIN" in msg, msg
            assert "vehicle 1:" not in msg
        lines = [r.getMessage() for r in caplog.records]
        assert any(ln.startswith("vehicle 2: waiting for EKF origin") for ln in lines), lines
        assert not any(ln.startswith("vehicle 1:") for ln in lines), lines
    finally:
        stop.set()
        feeder.join(5.0)
        for link in links:
            link.close()
