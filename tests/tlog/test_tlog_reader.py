"""Reader features on logs built with pymavlink: versions, signing, truncation, systems."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from tlog_helpers import T0_US, LogBuilder, mavlink, record, simple_flight

from gcs_ptpf.crc import crc16, crc16_columns
from gcs_ptpf.tlog import HOT_TYPES, parse_tlog, read_tlog
from gcs_ptpf.tlog.dialect import dtype_from_struct, msgid_of, specs


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 255))
def test_crc_matches_pymavlink(data, extra):
    from pymavlink.generator import mavcrc

    assert crc16(data, extra) == mavcrc.x25crc(data + bytes([extra])).crc
    assert crc16(data) == mavcrc.x25crc(data).crc


def test_vectorised_crc_matches_scalar():
    rng = np.random.default_rng(3)
    rows = rng.integers(0, 256, (50, 33), dtype=np.uint8)
    extra = rng.integers(0, 256, 50, dtype=np.uint8)
    got = crc16_columns(np.ascontiguousarray(rows.T), extra)
    assert got.tolist() == [crc16(r.tobytes(), int(e)) for r, e in zip(rows, extra, strict=True)]


def test_every_dialect_layout_matches_pymavlink():
    from pymavlink.dialects.v20 import ardupilotmega as mav

    assert set(specs()) == set(mav.mavlink_map)
    for msgid, cls in mav.mavlink_map.items():
        s = specs()[msgid]
        assert (s.name, s.crc_extra, s.length) == (cls.msgname, cls.crc_extra, cls.unpacker.size)
        assert s.dtype.names == tuple(cls.ordered_fieldnames)
    with pytest.raises(ValueError):
        dtype_from_struct(">I", ["a"])
    with pytest.raises(KeyError):
        msgid_of("NO_SUCH_MESSAGE")


def test_mavlink1_mavlink2_and_signed_packets_decode_identically():
    b = LogBuilder()
    for k, (version, signed) in enumerate([(1, False), (2, False), (2, True)]):
        mav = mavlink(version, sysid=k + 1, compid=1, signed=signed)
        for j in range(5):
            b.add(
                mav.local_position_ned_encode(
                    100 * j, 1.5 * j, -2.0, -3.25, 0.5, 0.25, -0.125
                ).pack(mav),
                T0_US + 1000 * (5 * k + j),
            )
    log = parse_tlog(b.data())
    assert len(log) == 15 and log.stats.corrupt == 0
    assert log.frames.version.tolist() == [1] * 5 + [2] * 10
    assert log.frames.signed.tolist() == [False] * 10 + [True] * 5
    lp = log.table("LOCAL_POSITION_NED")
    np.testing.assert_array_equal(lp["x"], np.tile(np.float32(1.5) * np.arange(5), 3))
    np.testing.assert_array_equal(lp["vz"], np.full(15, -0.125, np.float32))
    assert lp.sysid.tolist() == [1] * 5 + [2] * 5 + [3] * 5
    assert [log.raw(i) for i in range(15)] == b.packets


def test_zero_truncated_payload_is_padded():
    mav = mavlink(2)
    pkt = mav.local_position_ned_encode(1234, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
    assert pkt[1] < 28  # pymavlink truncated the trailing zero floats
    log = parse_tlog(record(pkt, T0_US) * 1 + record(pkt, T0_US + 1))
    lp = log.table("LOCAL_POSITION_NED")
    assert lp["time_boot_ms"].tolist() == [1234, 1234]
    assert lp["y"].tolist() == [2.0, 2.0] and lp["z"].tolist() == [0.0, 0.0]


def test_truncated_payload_at_end_of_file():
    mav = mavlink(2)
    pkt = mav.heartbeat_encode(0, 0, 0, 0, 0, 0).pack(mav)  # all-zero payload: one byte kept
    assert pkt[1] == 1
    log = parse_tlog(record(pkt, T0_US) + record(pkt, T0_US + 5))
    hb = log.table("HEARTBEAT")
    assert len(hb) == 2 and hb["custom_mode"].tolist() == [0, 0]


def test_mavlink1_without_extension_fields():
    mav = mavlink(1)
    pkt = mav.home_position_encode(
        -353623302, 1491657510, 590000, 1, 2, 3, [1, 0, 0, 0], 0, 0, 0
    ).pack(mav)
    log = parse_tlog(record(pkt, T0_US) + record(pkt, T0_US + 10))
    home = log.table("HOME_POSITION")
    assert home["latitude"].tolist() == [-353623302] * 2
    assert home["time_usec"].tolist() == [0, 0]  # an extension field MAVLink 1 does not carry
    np.testing.assert_array_equal(home["q"], [[1, 0, 0, 0]] * 2)


def test_unknown_message_ids_are_skipped_and_counted():
    b = simple_flight(10)
    unknown = bytes([0xFD, 3, 0, 0, 7, 1, 1, 0xDE, 0xBC, 0x0A, 1, 2, 3, 0x55, 0xAA])  # id 0x0ABCDE
    data = b.data()
    at = b.offsets[4]
    log = parse_tlog(data[:at] + record(unknown, T0_US + 1) + data[at:])
    assert len(log) == len(b.packets)
    assert log.stats.unknown == 1 and log.stats.unknown_ids == {0x0ABCDE: 1}
    assert log.stats.corrupt == 0


def test_directions_and_setpoint_targets():
    log = parse_tlog(simple_flight(30, sysid=4).data())
    assert log.systems == [4, 255]
    assert log.vehicle_ids == [4]
    sent = log.sent
    assert np.all(log.frames.sysid[sent] == 255) and np.all(log.frames.sysid[~sent] == 4)
    sp = log.table("SET_POSITION_TARGET_LOCAL_NED")
    assert len(sp) == 30 and set(sp["target_system"].tolist()) == {4}
    other = parse_tlog(simple_flight(30, sysid=4).data(), gcs_sysids=(4,))
    assert other.vehicle_ids == []  # with 4 declared a GCS, nothing is a vehicle


def test_table_filters_and_pymavlink_messages():
    b = LogBuilder()
    for sysid in (1, 2):
        for compid in (1, 2):
            mav = mavlink(2, sysid, compid)
            b.add(
                mav.attitude_encode(sysid * 10 + compid, 0, 0, 0, 0, 0, 0).pack(mav),
                T0_US + len(b.packets),
            )
    log = parse_tlog(b.data())
    assert log.table("ATTITUDE", 2)["time_boot_ms"].tolist() == [21, 22]
    assert log.table("ATTITUDE", 2, 1)["time_boot_ms"].tolist() == [21]
    assert len(log.table("GLOBAL_POSITION_INT")) == 0  # known, absent: empty table
    msgs = list(log.messages(["ATTITUDE"], sysid=1))
    assert [m.time_boot_ms for m in msgs] == [11, 12]
    assert msgs[0]._timestamp == pytest.approx(T0_US / 1e6)
    assert log.counts_by_system() == {1: {"ATTITUDE": 2}, 2: {"ATTITUDE": 2}}
    with pytest.raises(KeyError):
        log.table("NOT_A_MESSAGE")


def test_hot_types_decoded_eagerly_others_on_demand():
    log = parse_tlog(simple_flight(5).data())
    assert set(log.decoded_types) == set(HOT_TYPES)
    log.table("VFR_HUD")
    assert "VFR_HUD" in log.decoded_types


def test_read_tlog_from_path(tmp_path):
    p = tmp_path / "f.tlog"
    p.write_bytes(simple_flight(20).data())
    log = read_tlog(p)
    assert log.path == p and log.name == str(p) and len(log) == 20 * 2 + 2
    assert "records=42" in repr(log)


def test_stamps_use_big_endian_microseconds():
    mav = mavlink(2)
    pkt = mav.heartbeat_encode(2, 12, 0, 0, 4).pack(mav)
    stamp = 0x0005_1A15_D7F7_1A23  # the real log's first stamp
    log = parse_tlog(struct.pack(">Q", stamp) + pkt + struct.pack(">Q", stamp + 1) + pkt)
    assert log.frames.time_us.tolist() == [stamp, stamp + 1]
