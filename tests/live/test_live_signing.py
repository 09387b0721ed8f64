"""MAVLink 2 signing end to end: the ground station with flight.signing_key flies a signed mock
swarm (``sitl-mock --signing-key``); one without the key cannot arm it."""

from __future__ import annotations

from pathlib import Path

import pytest
from live_harness import fly, paper

from gcs_ptpf.errors import StartupError
from gcs_ptpf.tlog import read_tlog

pytestmark = pytest.mark.network

KEY = bytes(range(100, 132))


def test_gcs_with_the_key_flies_a_signed_swarm(tmp_path: Path) -> None:
    keyfile = tmp_path / "swarm.key"
    keyfile.write_text(KEY.hex() + "\n")
    tlog = tmp_path / "signed.tlog"
    f = fly(paper(duration=3.0, signing_key=str(keyfile)), mock={"signing_key": KEY}, tlog=tlog)
    m = f.truth
    assert m["stop_reason"] == "mission complete" and m["vehicles_out"] == []
    for i, link in enumerate(f.runner.links):
        c = link.counters
        assert c.unsigned == 0 and c.bad_signature == 0 and c.local_positions > 100, (i, c)
        assert link.codec.signature_counts()[0] > 100
    for i, s in enumerate(f.status):
        assert s["link"]["rx_unsigned"] == 0 and s["link"]["rx_bad_signature"] == 0, (i, s["link"])
        assert s["setpoints"].get("accepted", 0) >= m["ticks"], (i, s["setpoints"])
    log = read_tlog(tlog)
    assert log.stats.corrupt == 0
    # every frame on the wire, both ways, was signed (but the log's own "mission start"
    # STATUSTEXT marker, which is written to the log only)
    unsigned = [log.raw(k) for k in range(len(log)) if not log.raw(k)[2] & 0x01]
    assert len(unsigned) == 1 and unsigned[0][7] == 253 and unsigned[0][5] == 255, len(unsigned)


def test_gcs_without_the_key_cannot_arm_a_signed_swarm() -> None:
    f = fly(paper(duration=2.0, ready_timeout=3.0), mock={"signing_key": KEY}, expect_error=True)
    assert isinstance(f.error, StartupError), f.error
    assert "its frames are signed" in str(f.error) and "--signing-key" in str(f.error), f.error
    for i, s in enumerate(f.status):
        assert not s["armed"] and not s["setpoints"], (i, s)
        assert s["link"]["rx_unsigned"] > 0, (i, s["link"])


def test_gcs_with_a_wrong_key_is_refused(tmp_path: Path) -> None:
    keyfile = tmp_path / "wrong.key"
    keyfile.write_bytes(bytes(32))  # raw 32 bytes
    f = fly(paper(duration=2.0, ready_timeout=3.0, signing_key=str(keyfile)),
            mock={"signing_key": KEY}, expect_error=True)
    assert isinstance(f.error, StartupError), f.error
    assert "no heartbeat" in str(f.error)  # every frame of the vehicles refused, counted
    assert all(link.counters.bad_signature > 0 for link in f.runner.links)
    for i, s in enumerate(f.status):  # never answered: a udpin link answers only its vehicle
        assert not s["armed"] and not s["setpoints"] and s["link"]["rx_datagrams"] == 0, (i, s)


def test_link_with_a_key_refuses_unsigned_forged_and_replayed_frames() -> None:
    import socket
    import time

    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from gcs_ptpf.mavlink.link import VehicleLink
    from gcs_ptpf.mavlink.signing import sign_frames, timestamp_now
    from sitl_mock.links import free_port_base

    port = free_port_base(1)
    link = VehicleLink(0, f"udpin:127.0.0.1:{port}", 1, signing_key=KEY)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        ts = timestamp_now()
        pos = bytes(v.local_position_ned_encode(10, 1.0, 2.0, -3.0, 0, 0, 0).pack(v))
        good, ts = sign_frames(pos, KEY, 1, ts)
        forged, ts = sign_frames(bytes(v.local_position_ned_encode(20, 99.0, 0, 0, 0, 0, 0).pack(v)),
                                 bytes(32), 1, ts)
        for d in (good, good, forged, pos):  # the good one, its replay, a forgery, unsigned
            tx.sendto(d, ("127.0.0.1", port))
        deadline = time.monotonic() + 5.0
        while link.counters.unsigned + link.counters.bad_signature < 3:
            assert time.monotonic() < deadline, link.counters
            link.poll()
            time.sleep(0.005)
        c = link.counters
        assert c.local_positions == 1 and link.local is not None and link.local.position[0] == 1.0
        assert c.bad_signature == 2 and c.unsigned == 1 and c.bad == 0, c
        # what the link sends is signed
        link.send_accel_setpoint(5, (0.0, 0.0, 1.0))
        data, _ = tx.recvfrom(1024)
        assert data[2] & 0x01
    finally:
        tx.close()
        link.close()
