"""The fast-path framing must be byte-for-byte what pymavlink produces and decodes."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import wire
from sitl_mock.params import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, px4_params

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u8 = st.integers(0, 255)


def pymav(sysid: int, seq: int) -> mavlink2.MAVLink:
    m = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    m.seq = seq
    return m


@settings(max_examples=300, deadline=None)
@given(sysid=st.integers(1, 255), seq=u8, t=st.integers(0, 2**32 - 1),
       vals=st.lists(f32, min_size=6, max_size=6))
def test_local_position_ned_identical_to_pymavlink(sysid: int, seq: int, t: int,
                                                   vals: list[float]) -> None:
    f = wire.Framer(sysid)
    f.mav.seq = seq
    fast = f.frame(wire.LOCAL_POSITION_NED, t, *vals)
    ref = mavlink2.MAVLink_local_position_ned_message(t, *vals).pack(pymav(sysid, seq))
    assert fast == ref
    assert f.mav.seq == (seq + 1) % 256
    msg = mavlink2.MAVLink(None).parse_buffer(fast)[0]
    assert msg.get_type() == "LOCAL_POSITION_NED" and msg.get_srcSystem() == sysid
    assert msg.time_boot_ms == t


@settings(max_examples=200, deadline=None)
@given(custom=st.integers(0, 2**32 - 1), base=u8, status=u8, seq=u8)
def test_heartbeat_identical_to_pymavlink(custom: int, base: int, status: int, seq: int) -> None:
    f = wire.Framer(7)
    f.mav.seq = seq
    fast = f.frame(wire.HEARTBEAT, custom, 2, 12, base, status, 3)
    ref = mavlink2.MAVLink_heartbeat_message(2, 12, base, custom, status, 3).pack(pymav(7, seq))
    assert fast == ref


def test_zero_payload_is_truncated_as_mavlink2_requires() -> None:
    f = wire.Framer(1)
    b = f.frame(wire.LOCAL_POSITION_NED, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert b[1] == 1  # one byte kept
    msg = mavlink2.MAVLink(None).parse_buffer(b)[0]
    assert (msg.x, msg.vz) == (0.0, 0.0)


@settings(max_examples=300, deadline=None)
@given(vals=st.lists(f32, min_size=11, max_size=11), mask=st.integers(0, 0xFFFF),
       ts=u8, tc=u8, frame=u8, src=st.integers(1, 255))
def test_fast_setpoint_parser_agrees_with_pymavlink(vals: list[float], mask: int, ts: int,
                                                    tc: int, frame: int, src: int) -> None:
    msg = mavlink2.MAVLink_set_position_target_local_ned_message(
        123, ts, tc, frame, mask, *vals)
    buf = msg.pack(mavlink2.MAVLink(None, srcSystem=src, srcComponent=190))
    fast = wire.fast_setpoint(buf)
    assert fast is not None
    ref = wire.setpoint_from_message(mavlink2.MAVLink(None).parse_buffer(buf)[0])
    for a, b in zip(fast, ref, strict=True):
        assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


def test_fast_setpoint_rejects_corruption_and_other_frames() -> None:
    msg = mavlink2.MAVLink_set_position_target_local_ned_message(
        1, 1, 1, 1, 3135, 0, 0, 0, 0, 0, 0, 1.0, 0.0, 0.0, 0.0, 0.0)
    good = msg.pack(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190))
    assert wire.fast_setpoint(good) is not None
    for k in range(1, len(good)):
        bad = bytearray(good)
        bad[k] ^= 0x5A
        assert wire.fast_setpoint(bytes(bad)) is None  # CRC-16 catches any one-byte burst
    assert wire.fast_setpoint(good[:-1]) is None
    assert wire.fast_setpoint(good + good) is None  # two frames: the slow path handles it
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink2.MAVLink(None))
    assert wire.fast_setpoint(hb) is None


def test_param_table_bytewise_round_trip() -> None:
    t = px4_params(5)
    p = t.lookup("MAV_SYS_ID")
    assert p is not None and p.kind == MAV_PARAM_TYPE_INT32
    wire_value = t.encode(p)
    # bytewise: the int32 bits reinterpreted as a float, as PX4 sends it
    assert struct.pack("<f", wire_value) == struct.pack("<i", 5)
    assert t.decode("MAV_SYS_ID", wire_value, MAV_PARAM_TYPE_INT32) == 5.0
    q = t.lookup("COM_OF_LOSS_T")
    assert q is not None and q.kind == MAV_PARAM_TYPE_REAL32 and t.encode(q) == 1.0
    assert not t.set("NO_SUCH_PARAM", 1.0)
    assert not t.set("COM_OF_LOSS_T", math.nan)


@pytest.mark.parametrize("name", ["LOCAL_POSITION_NED", "HEARTBEAT", "ATTITUDE",
                                  "GLOBAL_POSITION_INT", "COMMAND_ACK", "SYS_STATUS",
                                  "EXTENDED_SYS_STATE", "POSITION_TARGET_LOCAL_NED"])
def test_specs_come_from_the_dialect(name: str) -> None:
    spec = getattr(wire, name)
    cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
    assert (spec.msgid, spec.crc_extra, spec.length) == (cls.id, cls.crc_extra, cls.unpacker.size)
