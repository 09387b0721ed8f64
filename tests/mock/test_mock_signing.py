"""``sitl-mock --signing-key``: the mock verifies like PX4/ArduPilot with a key set. Every frame
it sends is signed; unsigned, badly signed (a forged key) and replayed frames are refused and
counted; the ground station with the key is obeyed."""

from __future__ import annotations

from typing import Any

import pytest
from mock_gcs import ACCEL_ONLY, Gcs
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.mavlink.signing import sign_frames, timestamp_now

pytestmark = pytest.mark.network

KEY = bytes(range(1, 33))
FORGED = bytes(32)


def _signed_gcs(swarm: Any, key: bytes) -> Gcs:
    g = Gcs(swarm, 0)
    g.conn.setup_signing(key, sign_outgoing=True, link_id=7)
    return g


def test_signed_vehicle_obeys_the_key_and_refuses_forged_replayed_and_unsigned(make_swarm: Any) -> None:
    swarm = make_swarm(1, signing_key=KEY)
    gcs = _signed_gcs(swarm, KEY)
    try:
        hb = gcs.connect()
        raw = bytes(hb.get_msgbuf())
        assert raw[2] & 0x01, "the vehicle's heartbeat is not signed"
        assert gcs.conn.mav.signing.goodsig_count > 0 and gcs.conn.mav.signing.badsig_count == 0
        ack = gcs.arm()
        assert ack.result == 0 and swarm.vehicle(0).armed
        c = swarm.counters[0]
        # a setpoint signed with the right key, and the same bytes again (a replay)
        sp = mavlink2.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, ACCEL_ONLY, 0, 0, 0, 0, 0, 0, 0, 0, -1.0, 0, 0)
        good = bytes(sp.pack(gcs.conn.mav))
        port = swarm.listen_port(0)
        sock = gcs.conn.port
        before = dict(swarm.vehicle(0).setpoints)
        sock.sendto(good, ("127.0.0.1", port))
        gcs.pump(0.05)
        sock.sendto(good, ("127.0.0.1", port))  # replayed: same timestamp
        gcs.pump(0.05)
        after = dict(swarm.vehicle(0).setpoints)
        total = sum(after.values()) - sum(before.values())
        assert total == 1, (before, after)  # the original only
        assert c.rx_bad_signature == 1 and c.rx_unsigned == 0
        # forged: a valid frame signed with another key
        unsigned = bytes(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
                         .set_position_target_local_ned_encode(0, 1, 1, 1, ACCEL_ONLY, 0, 0, 0,
                                                               0, 0, 0, 0, 0, -1.0, 0, 0)
                         .pack(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)))
        forged, _ts = sign_frames(unsigned, FORGED, 7, timestamp_now() + 10_000)
        sock.sendto(forged, ("127.0.0.1", port))
        sock.sendto(unsigned, ("127.0.0.1", port))  # and not signed at all
        # an unsigned arm/disarm command: refused (no ACK, still armed)
        cmd = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        sock.sendto(bytes(cmd.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(cmd)),
                    ("127.0.0.1", port))
        gcs.pump(0.1)
        assert c.rx_bad_signature == 2 and c.rx_unsigned == 2, c
        assert sum(swarm.vehicle(0).setpoints.values()) == sum(after.values())
        assert swarm.vehicle(0).armed  # the forced disarm was never obeyed
    finally:
        gcs.close()


def test_without_a_key_the_mock_is_unchanged(make_swarm: Any) -> None:
    swarm = make_swarm(1)
    gcs = Gcs(swarm, 0)
    try:
        hb = gcs.connect()
        assert not bytes(hb.get_msgbuf())[2] & 0x01
        assert gcs.arm().result == 0
    finally:
        gcs.close()
