"""Playback over loopback: recorded positions at the recorded (time_boot_ms) pacing.

Pacing is judged in aggregate over hundreds of packets with generous bounds, so a busy shared
machine cannot fail it: the log's stamps come in 1 s bursts, and the test only asks that the
playback follows the smooth vehicle clock instead (no clumping, about the right total span).
"""

from __future__ import annotations

import random
import socket
import time

import numpy as np
import pytest
from tlog_helpers import T0_US, LogBuilder, free_udp_port, mavlink

from gcs_ptpf.errors import UserError
from gcs_ptpf.tlog import parse_tlog
from gcs_ptpf.tlog.playback import Playback
from gcs_ptpf.tlog.synth import synthesise_swarm_log

pytestmark = [pytest.mark.network, pytest.mark.timeout(120)]
SPEED = 10.0


def bursty_log(n: int = 400, rate_hz: float = 20.0) -> LogBuilder:
    mav = mavlink(2, 1, 1)
    b = LogBuilder()
    for k in range(n):
        burst_us = T0_US + 1_000_000 * int(k / rate_hz) + 900_000  # everything of a second at once
        if k % int(rate_hz) == 0:
            b.add(mav.heartbeat_encode(2, 12, 0x9D, 6 << 16, 4).pack(mav), burst_us)
        boot = 50_000 + round(k * 1000 / rate_hz)
        b.add(
            mav.local_position_ned_encode(boot, 0.5 * k, -0.25 * k, -10.0, 1, -0.5, 0).pack(mav),
            burst_us,
        )
    return b


def client():
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", dialect="ardupilotmega")
    return conn, conn.port.getsockname()[1]


def collect(conn, pb: Playback, limit_s: float = 60.0) -> list[tuple[float, object]]:
    """Receive until the playback is done and the socket is quiet; bounded by ``limit_s``."""
    got = []
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        msg = conn.recv_match(blocking=True, timeout=0.3)
        if msg is None:
            if pb.wait(0):
                break
            continue
        got.append((time.perf_counter(), msg))
    return got


def test_positions_and_pacing_follow_the_vehicle_clock():
    b = bursty_log()
    log = parse_tlog(b.data(), name="bursty.tlog")
    conn, port = client()
    try:
        with Playback(log, speed=SPEED, systems=[1], listen_ports=[0], send_ports=[port]) as pb:
            got = collect(conn, pb)
    finally:
        conn.close()
    assert pb.error is None
    lp = [(t, m) for t, m in got if m.get_type() == "LOCAL_POSITION_NED"]
    recorded = log.table("LOCAL_POSITION_NED")
    assert len(lp) >= 0.95 * len(recorded)  # loopback UDP: nothing should be lost
    boots = recorded["time_boot_ms"].tolist()
    index = [boots.index(m.time_boot_ms) for _, m in lp]
    assert index == sorted(index)  # in order
    for i, (_, m) in zip(index, lp, strict=True):  # the recorded values, exactly
        assert (m.x, m.y, m.z) == (
            float(recorded["x"][i]),
            float(recorded["y"][i]),
            float(recorded["z"][i]),
        )
    arrival = np.array([t for t, _ in lp])
    boot_s = np.array([m.time_boot_ms for _, m in lp]) / 1000.0
    # Total span: recorded span / speed (19.95 s / 10), allowing a slow machine to lag.
    ratio = (arrival[-1] - arrival[0]) / ((boot_s[-1] - boot_s[0]) / SPEED)
    assert 0.7 < ratio < 2.0, ratio
    # Spread out, not clumped like the 1 s bursts of the stamps (those would give ~95% near 0).
    gaps = np.diff(arrival)
    assert np.mean(gaps < 0.001) < 0.5
    # Heartbeats go out as recorded, byte for byte.
    hb_raw = [bytes(m.get_msgbuf()) for _, m in got if m.get_type() == "HEARTBEAT"]
    assert set(hb_raw) <= set(b.packets) and len(hb_raw) >= 19


def test_each_vehicle_on_its_own_endpoint(tmp_path):
    path = tmp_path / "swarm.tlog"
    synthesise_swarm_log(path, vehicles=2, duration_s=6, rate_hz=20)
    c1, p1 = client()
    c2, p2 = client()
    try:
        pb = Playback(path, speed=20, listen_ports=[0, 0], send_ports=[p1, p2])
        assert [e.sysid for e in pb.endpoints] == [1, 2]
        with pb:
            got1 = collect(c1, pb)
            got2 = collect(c2, pb, limit_s=5)
    finally:
        c1.close()
        c2.close()
    for got, sysid in ((got1, 1), (got2, 2)):
        assert {m.get_srcSystem() for _, m in got} == {sysid}  # no GCS setpoints, no other vehicle
        types = {m.get_type() for _, m in got}
        assert {"LOCAL_POSITION_NED", "HEARTBEAT"} <= types
        assert sum(m.get_type() == "LOCAL_POSITION_NED" for _, m in got) >= 0.95 * 120


def test_px4_port_convention():
    for _ in range(30):
        base_listen = random.randrange(30000, 60000)
        try:
            pb = Playback(
                parse_tlog(synth_two(), name="two"),
                base_listen_port=base_listen,
                base_send_port=40000,
            )
        except UserError:
            continue  # a port was taken: try another base
        try:
            assert [e.listen[1] for e in pb.endpoints] == [base_listen, base_listen + 1]
            assert [e.send_to for e in pb.endpoints] == [("127.0.0.1", 40000), ("127.0.0.1", 40001)]
        finally:
            pb.stop()
        return
    pytest.skip("no two consecutive free UDP ports found")


def synth_two() -> bytes:
    b = LogBuilder()
    for sysid in (1, 2):
        mav = mavlink(2, sysid, 1)
        b.add(mav.heartbeat_encode(2, 12, 0x9D, 6 << 16, 4).pack(mav), T0_US + sysid)
    return b.data()


def test_follows_the_ground_station_that_talks_to_it():
    log = parse_tlog(bursty_log(200).data())
    first, port = client()
    try:
        with Playback(log, speed=5, systems=[1], listen_ports=[0], send_ports=[port]) as pb:
            listen = pb.endpoints[0].listen
            gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            gcs.bind(("127.0.0.1", 0))
            gcs.settimeout(0.5)
            mav = mavlink(2, 255, 190)
            gcs.sendto(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), listen)
            received = 0
            deadline = time.monotonic() + 30
            while received < 20 and time.monotonic() < deadline:
                try:
                    gcs.recv(4096)
                    received += 1
                except TimeoutError:
                    pass
            gcs.close()
            pb.stop()
    finally:
        first.close()
    assert received >= 20
    assert pb.endpoints[0].send_to[1] != port


def test_refuses_bad_arguments():
    log = parse_tlog(synth_two())
    with pytest.raises(UserError, match="speed"):
        Playback(log, speed=0)
    with pytest.raises(UserError, match="no vehicle system"):
        Playback(log, systems=[7], listen_ports=[0], send_ports=[1])
    with pytest.raises(UserError, match="ports"):
        Playback(log, listen_ports=[0], send_ports=[1])


def test_command_line(tmp_path, capsys):
    from gcs_ptpf import cli

    path = tmp_path / "one.tlog"
    path.write_bytes(bursty_log(60).data())
    conn, port = client()
    try:
        rc = None
        for _ in range(20):
            listen = free_udp_port()
            rc = cli.main(
                [
                    "playback",
                    str(path),
                    "--speed",
                    "20",
                    "--systems",
                    "1",
                    "--base-listen-port",
                    str(listen),
                    "--base-send-port",
                    str(port),
                ]
            )
            if rc == 0:
                break
        assert rc == 0
        got = []
        while (m := conn.recv_match(blocking=True, timeout=0.5)) is not None:
            got.append(m)
    finally:
        conn.close()
    assert sum(m.get_type() == "LOCAL_POSITION_NED" for m in got) >= 55
    err = capsys.readouterr().err
    assert "system 1" in err and "sent" in err
    assert cli.main(["playback", str(tmp_path / "missing.tlog")]) == 2
    assert "no such file" in capsys.readouterr().err
