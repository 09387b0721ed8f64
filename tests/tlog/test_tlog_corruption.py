"""Corrupted input: empty, not a tlog, truncated, flipped bytes, random bytes.

Either a clear LogFormatError naming the file, or a log whose records are all genuine (byte for
byte an original packet at its original place) with the damage counted. Never a crash.
"""

from __future__ import annotations

import os
import random
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tlog_helpers import T0_US, LogBuilder, mavlink, simple_flight

from gcs_ptpf.errors import LogFormatError
from gcs_ptpf.tlog import parse_tlog, read_tlog


def mixed_log() -> LogBuilder:
    """MAVLink 1 and 2, signed and unsigned, three senders."""
    b = LogBuilder()
    v1 = mavlink(1, 1, 1)
    v2 = mavlink(2, 2, 1)
    v2s = mavlink(2, 3, 1, signed=True)
    for k in range(30):
        t = T0_US + k * 50_000
        b.add(v1.local_position_ned_encode(1000 + 50 * k, k, 2.0, -3.0, 0.5, 0.0, 0.1).pack(v1), t)
        b.add(v2.attitude_encode(2000 + 50 * k, 0.1, 0.2, 0.3, 0, 0, 0).pack(v2), t + 10)
        if k % 5 == 0:
            b.add(v2s.heartbeat_encode(2, 3, 0x81, 5, 4).pack(v2s), t + 20)
    return b


def packets_of(log):
    return [(int(log.frames.packet_start[i]), log.raw(i)) for i in range(len(log))]


def test_zero_length_file(tmp_path):
    p = tmp_path / "empty.tlog"
    p.write_bytes(b"")
    with pytest.raises(LogFormatError, match=r"empty\.tlog: empty file"):
        read_tlog(p)


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(LogFormatError, match="no such file"):
        read_tlog(tmp_path / "nope.tlog")
    with pytest.raises(LogFormatError, match="directory"):
        read_tlog(tmp_path)


@pytest.mark.parametrize(
    ("content", "hint"),
    [
        (os.urandom(0) + random.Random(1).randbytes(50_000), "no valid record"),
        (b"time,lat,lon\n" * 500, "no valid record"),
        (b"ULog\x01\x12\x35" + bytes(4000), "PX4 ULog"),
        (b"\xa3\x95\x80" + bytes(4000), "DataFlash"),
        (b"\x00" * 7, "no valid record"),
    ],
)
def test_not_a_tlog(tmp_path, content, hint):
    p = tmp_path / "x.bin"
    p.write_bytes(content)
    with pytest.raises(LogFormatError, match=hint) as exc:
        read_tlog(p)
    assert str(p) in str(exc.value)


def test_raw_mavlink_stream_without_stamps_is_refused(tmp_path):
    raw = b"".join(simple_flight(50).packets)  # packets back to back, no tlog stamps
    p = tmp_path / "capture.mavlink"
    p.write_bytes(raw)
    with pytest.raises(LogFormatError, match="raw MAVLink capture"):
        read_tlog(p)


def test_every_truncation_of_the_tail_keeps_what_came_before():
    b = mixed_log()
    data = b.data()
    ends = [o + 8 + len(p) for o, p in zip(b.offsets, b.packets, strict=True)]
    for cut in range(b.offsets[-3], len(data) + 1):
        log = parse_tlog(data[:cut])
        complete = sum(1 for e in ends if e <= cut)
        assert len(log) == complete, cut
        assert [log.raw(i) for i in range(len(log))] == b.packets[:complete]
        tail = log.stats.truncated_tail
        if cut in ends:
            assert tail is None, cut
        else:
            assert tail is not None and tail.offset == b.offsets[complete], cut
            assert tail.offset + tail.available == cut
        assert log.stats.corrupt == 0


def test_truncated_inside_the_only_record(tmp_path):
    data = simple_flight(1).data()
    with pytest.raises(LogFormatError, match="no valid record"):
        parse_tlog(data[:20], name="short.tlog")


def test_garbage_between_records_is_one_counted_region():
    b = mixed_log()
    data = b.data()
    at = b.offsets[10]
    junk = bytes(random.Random(7).randrange(256) for _ in range(37))
    log = parse_tlog(data[:at] + junk + data[at:])
    assert len(log) == len(b.packets)
    assert log.stats.garbage_regions == 1 and log.stats.garbage_bytes == 37
    assert log.stats.corrupt == 1


def test_flipped_payload_byte_is_a_crc_error_and_neighbours_survive():
    b = mixed_log()
    data = bytearray(b.data())
    k = 7
    data[b.offsets[k] + 8 + 12] ^= 0x40  # inside the payload of record k
    log = parse_tlog(bytes(data))
    assert len(log) == len(b.packets) - 1
    assert log.stats.crc_errors == 1 and log.stats.corrupt == 1
    assert [log.raw(i) for i in range(len(log))] == b.packets[:k] + b.packets[k + 1 :]


def test_flipped_length_byte_resynchronises():
    b = mixed_log()
    data = bytearray(b.data())
    k = 12
    data[b.offsets[k] + 9] ^= 0x20  # the length byte: a sequential walk would derail here
    log = parse_tlog(bytes(data))
    assert [log.raw(i) for i in range(len(log))] == b.packets[:k] + b.packets[k + 1 :]
    assert log.stats.corrupt == 1


def test_stamp_spike_is_repaired_and_counted():
    b = mixed_log()
    data = bytearray(b.data())
    k = 20
    bad = b.stamps[k] + 10 * 365 * 86_400 * 10**6  # ten years off, packet intact
    data[b.offsets[k] : b.offsets[k] + 8] = struct.pack(">Q", bad)
    log = parse_tlog(bytes(data))
    assert len(log) == len(b.packets)
    assert log.stats.repaired_stamps == 1
    assert log.frames.time_us[k] == b.stamps[k - 1]
    assert log.duration_s == pytest.approx((max(b.stamps) - min(b.stamps)) / 1e6)


def unsigned_part(packet: bytes) -> bytes:
    """A packet without its signature: the CRC does not cover it and no key checks it here."""
    return packet[:-13] if packet[0] == 0xFD and packet[2] & 1 else packet


def check_genuine(log, b: LogBuilder) -> None:
    """Every accepted record is an original packet, at its original offset."""
    original = {o + 8: p for o, p in zip(b.offsets, b.packets, strict=True)}
    for pos, pkt in packets_of(log):
        assert pos in original
        assert unsigned_part(original[pos]) == unsigned_part(pkt)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    flips=st.lists(st.tuples(st.integers(0, 10**9), st.integers(1, 255)), min_size=1, max_size=3)
)
def test_flipped_bytes_never_give_wrong_records(flips):
    b = mixed_log()
    data = bytearray(b.data())
    hit = set()
    for pos, x in flips:
        data[pos % len(data)] ^= x
        hit.add(pos % len(data))
    try:
        log = parse_tlog(bytes(data))
    except LogFormatError:
        assert any(p < 200 for p in hit)  # only if the head was hit
        return
    check_genuine(log, b)
    got = {pos for pos, _ in packets_of(log)}
    lost = 0
    for o, p in zip(b.offsets, b.packets, strict=True):
        touched = any(o <= h < o + 8 + len(p) for h in hit)
        if not touched:
            assert o + 8 in got, f"intact record at {o} lost"
            i = int(np.flatnonzero(log.frames.packet_start == o + 8)[0])
            assert log.frames.time_us[i] == b.stamps[b.offsets.index(o)]
        elif o + 8 not in got:
            lost += 1
    if lost:
        assert log.stats.corrupt + log.stats.unknown + (log.stats.truncated_tail is not None) >= 1


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=3000))
def test_random_bytes_never_crash(data):
    from pymavlink.dialects.v20 import ardupilotmega

    try:
        log = parse_tlog(data)
    except LogFormatError:
        return
    mav = ardupilotmega.MAVLink(None)
    for i in range(len(log)):
        mav.decode(bytearray(log.raw(i)))  # pymavlink agrees each record is a valid packet


@settings(max_examples=100, deadline=None)
@given(junk=st.binary(min_size=1, max_size=400), at=st.integers(0, 10**6))
def test_valid_log_with_junk_spliced_in(junk, at):
    b = mixed_log()
    data = b.data()
    k = at % (len(b.offsets) - 1) + 1
    cut = b.offsets[k]
    log = parse_tlog(data[:cut] + junk + data[cut:])
    # Records before the junk are intact and recovered; records after it shifted by len(junk).
    shifted = LogBuilder()
    shifted.offsets = [o if o < cut else o + len(junk) for o in b.offsets]
    shifted.packets = b.packets
    check_genuine(log, shifted)
    assert len(log) >= len(b.packets) - 1  # junk may at most swallow the record it abuts
    assert log.stats.corrupt + log.stats.unknown >= 1 or len(log) == len(b.packets)
