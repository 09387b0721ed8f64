"""Robustness: thousands of random and mutated frames; the vehicle keeps answering and counts."""

from __future__ import annotations

import random
import socket
import struct

import pytest
from mock_gcs import ACCEL_ONLY, Gcs, offboard_airborne
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

pytestmark = pytest.mark.network


def valid_frames(rng: random.Random, target: int) -> list[bytes]:
    """A pool of well-formed frames from a GCS (ids 255/190): commands, setpoints, params."""
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    msgs = [
        mav.heartbeat_encode(6, 8, 0, 0, 4),
        mav.command_long_encode(target, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0),
        mav.set_position_target_local_ned_encode(0, target, 1, 1, ACCEL_ONLY, 0, 0, 0, 0, 0, 0,
                                                 0.1, 0.0, 0.0, 0, 0),
        mav.param_request_read_encode(target, 1, b"COM_OF_LOSS_T", -1),
        mav.timesync_encode(0, 42),
        mav.rc_channels_override_encode(target, 1, *([1500] * 8)),  # known, not handled
        mav.gps_raw_int_encode(0, 3, 1, 2, 3, 4, 5, 6, 7, 8),
    ]
    out = []
    for m in msgs:
        out.append(m.pack(mav))
        mav.seq = (mav.seq + 1) % 256
    return out


def mutate(rng: random.Random, frame: bytes) -> bytes:
    b = bytearray(frame)
    kind = rng.randrange(6)
    if kind == 0:  # flip bytes
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] ^= rng.randrange(1, 256)
    elif kind == 1:  # truncate
        b = b[: rng.randrange(1, len(b))]
    elif kind == 2:  # garbage prefix and suffix
        b = bytearray(rng.randbytes(rng.randint(1, 30))) + b + bytearray(rng.randbytes(5))
    elif kind == 3:  # wrong length byte
        b[1] = rng.randrange(256)
    elif kind == 4:  # unknown message id, otherwise well-formed CRC-less frame
        b[7:10] = struct.pack("<I", rng.randrange(60000, 2**24))[:3]
    else:  # two frames glued, the first one cut
        b = b[: len(b) // 2] + bytearray(frame)
    return bytes(b)


def test_fuzzed_input_is_counted_never_fatal(make_swarm) -> None:
    rng = random.Random(1234)
    s = make_swarm(1)
    g = Gcs(s, 0)
    offboard_airborne(g)
    pool = valid_frames(rng, 1)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = ("127.0.0.1", s.listen_port(0))
    sent = {"random": 0, "mutated": 0, "valid": 0, "nan": 0}
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        for k in range(4000):
            r = rng.random()
            if r < 0.3:
                raw.sendto(rng.randbytes(rng.randint(1, 300)), dest)
                sent["random"] += 1
            elif r < 0.85:
                raw.sendto(mutate(rng, rng.choice(pool)), dest)
                sent["mutated"] += 1
            elif r < 0.95:
                raw.sendto(rng.choice(pool), dest)
                sent["valid"] += 1
            else:
                bad = rng.choice([float("nan"), float("inf"), 1e30, -1e12])
                m = mav.set_position_target_local_ned_encode(
                    0, 1, 1, 1, ACCEL_ONLY, 0, 0, 0, 0, 0, 0, bad, 0, 0, 0, 0)
                raw.sendto(m.pack(mav), dest)
                sent["nan"] += 1
            if k % 100 == 99:
                g.setpoint(acc=(0.0, 0.0, 0.0))  # keep OFFBOARD alive
                g.pump(0.02)
    finally:
        raw.close()
    g.pump(0.2)
    link = s.vehicle(0).link
    vs = s.vehicle(0)
    # it still answers, and stayed in control of itself
    ack = g.command(512, 148)
    assert ack.result == 0
    assert vs.mode == "OFFBOARD" and vs.armed
    # everything was counted: garbage and broken frames, unknown ids, refused setpoints
    assert link["rx_datagrams"] >= 4000
    assert link["rx_bad"] > 1000
    assert link["rx_unknown"] > 50
    assert link["rx_unhandled"] > 10
    assert vs.setpoints.get("nan", 0) + vs.setpoints.get("huge", 0) == sent["nan"]
    assert vs.setpoints_accepted > 100
    # the NaN/huge setpoints never reached the physics
    assert s.truth().positions[0, 2] == pytest.approx(2.0, abs=0.5)
    v = s.truth().velocities[0]
    assert abs(v[2]) < 1.0 and all(abs(x) < 20 for x in v)
