"""The synthetic swarm log and its vectorised encoder agree with pymavlink."""

from __future__ import annotations

from collections import Counter

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from tlog_helpers import mavlink

from gcs_ptpf.tlog import read_tlog
from gcs_ptpf.tlog.dialect import msgid_of, specs
from gcs_ptpf.tlog.synth import encode_v2, synthesise_swarm_log

finite = st.floats(-1e4, 1e4, allow_nan=False, width=32)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.lists(finite, min_size=6, max_size=6), st.integers(0, 255))
def test_encoder_is_byte_identical_to_pymavlink(boot, xyz, seq):
    spec = specs()[msgid_of("LOCAL_POSITION_NED")]
    values = np.zeros(1, dtype=spec.dtype)
    values["time_boot_ms"] = boot
    for name, v in zip(("x", "y", "z", "vx", "vy", "vz"), xyz, strict=True):
        values[name] = v
    packets, lengths = encode_v2(spec, values, 7, 1, seq)
    mine = packets[0, : lengths[0]].tobytes()
    mav = mavlink(2, 7, 1)
    mav.seq = seq
    assert mine == mav.local_position_ned_encode(boot, *xyz).pack(mav)


def test_small_swarm_log_reads_the_same_in_pymavlink(tmp_path):
    from pymavlink import mavutil

    path = tmp_path / "swarm.tlog"
    info = synthesise_swarm_log(path, vehicles=3, duration_s=20, rate_hz=20)
    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    count: Counter[str] = Counter()
    senders: Counter[int] = Counter()
    while (msg := m.recv_match()) is not None:
        count[msg.get_type()] += 1
        senders[msg.get_srcSystem()] += 1
    m.close()
    assert "BAD_DATA" not in count
    assert dict(count) == info.counts
    assert sum(count.values()) == info.records == 3 * (400 + 20 + 400) + 20
    log = read_tlog(path)
    assert log.counts == info.counts and log.stats.corrupt == 0
    assert log.vehicle_ids == [1, 2, 3]
    v = log.vehicle(2)
    assert len(v.setpoints) == 400 and v.modes[0].mode == "OFFBOARD" and v.modes[0].armed
    np.testing.assert_allclose(np.diff(v.local_position.t), 0.05, atol=1e-9)
    assert np.all(np.diff(log.frames.time_us) >= 0)
