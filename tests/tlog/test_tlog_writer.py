"""TlogWriter: a two-way log that pymavlink and our reader read back identically."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from tlog_helpers import T0_US, mavlink

from gcs_ptpf.tlog import TlogWriter, read_tlog


def sample_packets() -> list[bytes]:
    veh1 = mavlink(1, 1, 1)
    veh2 = mavlink(2, 2, 1, signed=True)
    gcs = mavlink(2, 255, 190)
    out = []
    for k in range(20):
        out.append(veh1.heartbeat_encode(2, 3, 0x81, 5, 4).pack(veh1))
        out.append(veh2.local_position_ned_encode(100 * k, k, -k, -2.0, 0.5, 0, 0).pack(veh2))
        out.append(
            gcs.set_position_target_local_ned_encode(
                k, 2, 1, 1, 0x0C00, k + 0.5, -k, -2.0, 0, 0, 0, 0, 0, 0, 0, 0
            ).pack(gcs)
        )
    return out


def test_round_trip_through_pymavlink_and_our_reader(tmp_path):
    from pymavlink import mavutil

    path = tmp_path / "flight.tlog"
    packets = sample_packets()
    stamps = [T0_US + 20_000 * i for i in range(len(packets))]
    with TlogWriter(path) as w:
        for p, t in zip(packets, stamps, strict=True):
            w.write(p, t)
    assert w.closed and w.records == len(packets)

    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    theirs = []
    while (msg := m.recv_match()) is not None:
        theirs.append(msg)
    m.close()
    assert [bytes(x.get_msgbuf()) for x in theirs] == packets
    assert [round(x._timestamp * 1e6) for x in theirs] == stamps

    log = read_tlog(path)
    assert [log.raw(i) for i in range(len(log))] == packets
    assert log.frames.time_us.tolist() == stamps
    assert log.stats.corrupt == 0 and log.stats.truncated_tail is None
    lp = log.table("LOCAL_POSITION_NED")
    lp_theirs = [x for x in theirs if x.get_type() == "LOCAL_POSITION_NED"]
    np.testing.assert_array_equal(lp["x"], np.float32([x.x for x in lp_theirs]))
    assert int(log.sent.sum()) == 20  # the GCS's setpoints


def test_default_stamp_is_now(tmp_path):
    mav = mavlink(2)
    before = time.time_ns() // 1000
    with TlogWriter(tmp_path / "a.tlog") as w:
        w.write(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
        w.write(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav))
    after = time.time_ns() // 1000
    stamps = read_tlog(tmp_path / "a.tlog").frames.time_us
    assert np.all((stamps >= before) & (stamps <= after))


def test_refuses_what_is_not_one_packet(tmp_path):
    mav = mavlink(2)
    pkt = mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav)
    with TlogWriter(tmp_path / "b.tlog") as w:
        with pytest.raises(ValueError, match="not a MAVLink packet"):
            w.write(b"hello")
        with pytest.raises(ValueError, match="declares"):
            w.write(pkt + pkt)
        with pytest.raises(ValueError, match="declares"):
            w.write(pkt[:-1])
        with pytest.raises(ValueError, match="unsigned 64-bit"):
            w.write(pkt, -1)
    with pytest.raises(ValueError, match="closed"):
        w.write(pkt, 1)
    assert (tmp_path / "b.tlog").read_bytes() == b""


def test_append_flush_and_write_message(tmp_path):
    mav = mavlink(2)
    path = tmp_path / "c.tlog"
    w = TlogWriter(path)
    with pytest.raises(ValueError, match="never packed"):
        w.write_message(mav.heartbeat_encode(6, 8, 0, 0, 0), T0_US)
    w.write_message(mav.heartbeat_encode(6, 8, 0, 0, 0), T0_US, mav=mav)
    w.flush()
    assert len(path.read_bytes()) > 8
    w.close()
    with TlogWriter(path, append=True) as w2:
        w2.write(mav.heartbeat_encode(6, 8, 0, 0, 0).pack(mav), T0_US + 1)
    assert len(read_tlog(path)) == 2


def test_concurrent_writers_do_not_interleave_records(tmp_path):
    path = tmp_path / "d.tlog"
    packets = sample_packets()
    with TlogWriter(path, buffer_size=512) as w:

        def worker(offset: int) -> None:
            for i in range(200):
                w.write(packets[(i + offset) % len(packets)], T0_US + i)

        threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    log = read_tlog(path)
    assert len(log) == 800 and log.stats.corrupt == 0


def test_records_reach_the_file_within_the_flush_interval_without_close(tmp_path):
    """A writer never closed (its process killed) has put every record older than
    flush_interval in the file: by the next write, or by its flusher thread when idle."""
    path = tmp_path / "live.tlog"
    packets = sample_packets()
    w = TlogWriter(path, flush_interval=0.1)
    try:
        w.write(packets[0])
        w.write(packets[1])  # within 0.1 s of the open: may still be buffered
        deadline = time.monotonic() + 5.0
        while path.stat().st_size < 8 * 2 + len(packets[0]) + len(packets[1]):
            assert time.monotonic() < deadline, "the idle flusher never flushed"
            time.sleep(0.01)
        time.sleep(0.12)
        w.write(packets[2])  # > 0.1 s since the last flush: this write flushes
        assert path.stat().st_size == sum(8 + len(p) for p in packets[:3])
        assert len(read_tlog(path)) == 3
    finally:
        w.close()
