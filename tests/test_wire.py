"""The hot-path codec (gcs_ptpf.mavlink.wire, gcs_ptpf.crc) against pymavlink, byte for byte."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

try:  # the pure-Python reference in newer pymavlink; in 2.4.40 x25crc is the pure one
    from pymavlink.generator.mavcrc import x25crc_slow
except ImportError:  # pymavlink 2.4.40, the declared range's lower end
    from pymavlink.generator.mavcrc import x25crc as x25crc_slow

from gcs_ptpf.crc import crc16, crc16_hqx
from gcs_ptpf.mavlink.wire import (
    LOCAL_POSITION_NED,
    SET_POSITION_TARGET_LOCAL_NED,
    Frame,
    decode_local_position_ned,
    pack_accel_setpoint,
    pack_frame,
    split_datagram,
)

f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


def test_crc_check_value_and_reference() -> None:
    # CRC-16/MCRF4XX check value of "123456789" (the CRC catalogue's defining test)
    assert crc16(b"123456789") == 0x6F91
    assert crc16(b"") == 0xFFFF
    assert crc16_hqx(b"123456789") == 0x6F91
    for data in (b"\x00", bytes(range(256))):
        assert crc16(data) == x25crc_slow(data).crc


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=300), extra=st.integers(0, 255), split=st.integers(0, 300))
def test_crc_equals_pymavlink_and_continues(data: bytes, extra: int, split: int) -> None:
    assert crc16(data, extra) == x25crc_slow(data + bytes((extra,))).crc
    assert crc16_hqx(data) == x25crc_slow(data).crc  # the fallback without fastcrc
    head, tail = data[:split], data[split:]
    assert crc16(tail, crc=crc16(head)) == crc16(data)


@settings(max_examples=300, deadline=None)
@given(seq=st.integers(0, 255), src=st.integers(1, 255), target=st.integers(1, 255),
       t=st.integers(0, 2**32 - 1), acc=st.lists(f32, min_size=3, max_size=3),
       mask=st.sampled_from([3135, 1087, 0x0DF8, 0x0FF8]))
def test_setpoint_frame_identical_to_pymavlink(seq: int, src: int, target: int, t: int,
                                               acc: list[float], mask: int) -> None:
    mav = mavlink2.MAVLink(None, srcSystem=src, srcComponent=190)
    mav.seq = seq
    ref = mav.set_position_target_local_ned_encode(t, target, 1, 1, mask, 0, 0, 0, 0, 0, 0,
                                                   *acc, 0, 0).pack(mav)
    ours = pack_frame(SET_POSITION_TARGET_LOCAL_NED, seq, src, 190, t, 0.0, 0.0, 0.0, 0.0, 0.0,
                      0.0, *acc, 0.0, 0.0, mask, target, 1, 1)
    assert ours == bytes(ref)
    assert pack_accel_setpoint(seq, src, 190, target, t, 1, mask, *acc) == bytes(ref)


def test_accel_setpoint_refuses_a_frame_that_would_be_trimmed() -> None:
    with pytest.raises(ValueError, match="coordinate_frame 0"):
        pack_accel_setpoint(0, 255, 190, 1, 0, 0, 3135, 0.0, 0.0, 0.0)


def _local(mav: mavlink2.MAVLink, t: int, vals: list[float]) -> bytes:
    return bytes(mav.local_position_ned_encode(t, *vals).pack(mav))


@settings(max_examples=300, deadline=None)
@given(sysid=st.integers(1, 255), seq=st.integers(0, 255), t=st.integers(0, 2**32 - 1),
       vals=st.lists(f32 | st.just(0.0), min_size=6, max_size=6))
def test_split_decodes_local_position_as_pymavlink(sysid: int, seq: int, t: int,
                                                   vals: list[float]) -> None:
    """Trailing zero fields are trimmed from MAVLink 2 payloads: the padded decode must match."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq
    buf = _local(mav, t, vals)
    (frame,) = list(split_datagram(buf))
    assert isinstance(frame, Frame)
    assert (frame.msgid, frame.sysid, frame.compid, frame.seq, frame.raw) == (32, sysid, 1, seq, buf)
    ref = mavlink2.MAVLink(None).parse_buffer(buf)[0]
    tb, pos, vel = decode_local_position_ned(frame.payload)
    assert tb == ref.time_boot_ms
    assert pos + vel == (ref.x, ref.y, ref.z, ref.vx, ref.vy, ref.vz)


def test_split_yields_every_frame_of_a_datagram_and_hands_on_the_rest() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    a = _local(mav, 10, [1, 2, 3, 4, 5, 6])
    b = bytes(mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav))
    v1 = mavlink2.MAVLink(None, srcSystem=4, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    c = bytes(v1.attitude_encode(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(v1, force_mavlink1=True))
    assert c[0] == 0xFE
    out = list(split_datagram(a + b + c))
    assert [(f.msgid, f.sysid) for f in out if isinstance(f, Frame)] == [(32, 3), (0, 3), (30, 4)]
    # a CRC failure: everything from that frame on goes to pymavlink, the frames before are kept
    bad = bytearray(b)
    bad[12] ^= 0x40
    out = list(split_datagram(a + bytes(bad) + c))
    assert isinstance(out[0], Frame) and out[1:] == [bytes(bad) + c]
    # garbage first, a truncated frame, an unknown message id: all raw
    assert list(split_datagram(b"\x01\x02" + a)) == [b"\x01\x02" + a]
    assert list(split_datagram(a[:-3])) == [a[:-3]]
    unknown = bytearray(a)
    unknown[7:10] = (0xF0, 0xFF, 0x00)
    assert list(split_datagram(bytes(unknown))) == [bytes(unknown)]
    assert list(split_datagram(b"")) == []


def test_signed_frames_are_left_to_pymavlink() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    mav.signing.secret_key = bytes(32)
    mav.signing.link_id = 1
    mav.signing.sign_outgoing = True
    buf = _local(mav, 10, [1, 2, 3, 4, 5, 6])
    assert buf[2] & 0x01 and list(split_datagram(buf)) == [buf]


def test_payload_longer_than_the_message_is_refused() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    buf = bytearray(_local(mav, 10, [1, 2, 3, 4, 5, 6]))
    assert buf[1] == LOCAL_POSITION_NED.length
    buf[1] += 1  # declares one byte more than LOCAL_POSITION_NED has
    assert list(split_datagram(bytes(buf) + b"\x00")) == [bytes(buf) + b"\x00"]


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_non_finite_values_decode_as_they_are(value: float) -> None:
    """The codec is faithful; refusing a NaN state is the link's job (tests/live/test_link.py)."""
    mav = mavlink2.MAVLink(None, srcSystem=3, srcComponent=1)
    (f,) = list(split_datagram(_local(mav, 1, [value, 0, 0, 0, 0, 1])))
    assert isinstance(f, Frame)
    _t, pos, _vel = decode_local_position_ned(f.payload)
    assert pos[0] != pos[0] if math.isnan(value) else pos[0] == value


@settings(max_examples=200, deadline=None)
@given(seq=st.integers(0, 255), t=st.integers(0, 2**32 - 1), mask=st.sampled_from([3072, 3079, 3135]),
       vals=st.lists(f32, min_size=9, max_size=9))
def test_setpoint_with_position_and_velocity_equals_pymavlink(seq: int, t: int, mask: int,
                                                              vals: list[float]) -> None:
    from gcs_ptpf.mavlink.wire import pack_setpoint

    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.seq = seq
    msg = mav.set_position_target_local_ned_encode(t, 3, 1, 1, mask, *vals, 0.0, 0.0)
    want = msg.pack(mav)
    got = pack_setpoint(seq, 255, 190, 3, t, 1, mask, tuple(vals[0:3]), tuple(vals[3:6]),
                        tuple(vals[6:9]))
    assert got == want
