"""The real ArduCopter flight log (tests/data/README.md), read completely and cross-checked.

The expected numbers below were counted once, independently of gcs_ptpf, with pymavlink 2.4.50:

    from pymavlink import mavutil
    path = "tests/data/real_arducopter_flight.tlog"
    m = mavutil.mavlink_connection(path, dialect="ardupilotmega")
    while (msg := m.recv_match()) is not None:
        count[msg.get_type()] += 1; senders[(msg.get_srcSystem(), msg.get_srcComponent())] += 1
        stamps.append(msg._timestamp)

BAD_DATA is pymavlink's name for a packet that fails the CRC; its count is the number of corrupt
records. ``test_pymavlink_still_counts_the_same`` re-runs that count so constants and parser stay
honest.
"""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from gcs_ptpf.tlog import read_tlog

PYMAVLINK_COUNTS = {
    "POWER_STATUS": 2869,
    "SYS_STATUS": 2868,
    "MEMINFO": 2861,
    "MISSION_CURRENT": 2860,
    "FENCE_STATUS": 2859,
    "GPS_RAW_INT": 2858,
    "NAV_CONTROLLER_OUTPUT": 2858,
    "RAW_IMU": 2856,
    "SCALED_PRESSURE": 2855,
    "SCALED_IMU2": 2852,
    "GLOBAL_POSITION_INT": 2833,
    "RC_CHANNELS": 2832,
    "SERVO_OUTPUT_RAW": 2831,
    "RC_CHANNELS_RAW": 2831,
    "ATTITUDE": 2829,
    "AHRS2": 2828,
    "VIBRATION": 2827,
    "MOUNT_STATUS": 2825,
    "EKF_STATUS_REPORT": 2824,
    "VFR_HUD": 2815,
    "AHRS": 2814,
    "HWSTATUS": 2813,
    "SYSTEM_TIME": 2812,
    "TERRAIN_REPORT": 2675,
    "HEARTBEAT": 2421,
    "RADIO": 1370,
    "RADIO_STATUS": 1370,
    "BAD_DATA": 1314,
    "LOCAL_POSITION_NED": 1161,
    "PARAM_VALUE": 497,
    "PARAM_REQUEST_READ": 290,
    "SENSOR_OFFSETS": 260,
    "REQUEST_DATA_STREAM": 92,
    "STATUSTEXT": 25,
    "COMMAND_LONG": 4,
    "COMMAND_ACK": 2,
}
PYMAVLINK_SENDERS = {(1, 1): 70977, (51, 68): 2740, (255, 0): 1760}
PYMAVLINK_FIRST_STAMP_S = 1436056003.484195
PYMAVLINK_LAST_STAMP_S = 1436057380.5129719
VALID = sum(v for k, v in PYMAVLINK_COUNTS.items() if k != "BAD_DATA")


def pymavlink_messages(path, types=None):
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    try:
        while (msg := m.recv_match(type=types)) is not None:
            yield msg
    finally:
        m.close()


def test_pymavlink_still_counts_the_same(real_log_path):
    count: Counter[str] = Counter()
    senders: Counter[tuple[int, int]] = Counter()
    stamps = []
    for msg in pymavlink_messages(real_log_path):
        count[msg.get_type()] += 1
        if msg.get_type() != "BAD_DATA":
            senders[(msg.get_srcSystem(), msg.get_srcComponent())] += 1
        stamps.append(msg._timestamp)
    assert dict(count) == PYMAVLINK_COUNTS
    assert dict(senders) == PYMAVLINK_SENDERS
    assert stamps[0] == pytest.approx(PYMAVLINK_FIRST_STAMP_S, abs=1e-6)
    assert stamps[-1] == pytest.approx(PYMAVLINK_LAST_STAMP_S, abs=1e-6)


def test_counts_per_type_match_pymavlink(real_log):
    expected = {k: v for k, v in PYMAVLINK_COUNTS.items() if k != "BAD_DATA"}
    assert real_log.counts == expected
    assert len(real_log) == VALID == 75477  # the README's figure


def test_corrupt_and_truncated_records_are_counted(real_log):
    st = real_log.stats
    assert st.crc_errors == PYMAVLINK_COUNTS["BAD_DATA"]
    assert st.corrupt == PYMAVLINK_COUNTS["BAD_DATA"]
    assert st.garbage_regions == 0 and st.unknown == 0 and st.repaired_stamps == 0
    # The file stops inside its last record: a 25-byte GCS heartbeat of which 19 bytes remain.
    tail = st.truncated_tail
    assert tail is not None
    assert tail.offset + tail.available == real_log.size_bytes
    assert tail.needed is not None and tail.available < tail.needed


def test_systems_components_and_duration(real_log):
    assert real_log.systems == sorted({s for s, _ in PYMAVLINK_SENDERS})
    assert real_log.components == {s: [c] for s, c in PYMAVLINK_SENDERS}
    senders = Counter(
        zip(real_log.frames.sysid.tolist(), real_log.frames.compid.tolist(), strict=True)
    )
    assert dict(senders) == PYMAVLINK_SENDERS
    assert real_log.start_us / 1e6 == pytest.approx(PYMAVLINK_FIRST_STAMP_S, abs=1e-6)
    assert real_log.duration_s == pytest.approx(
        PYMAVLINK_LAST_STAMP_S - PYMAVLINK_FIRST_STAMP_S, abs=1e-5
    )
    assert real_log.vehicle_ids == [1]
    # What the ground station sent (sysid 255) is told apart from what it received.
    assert int(real_log.sent.sum()) == PYMAVLINK_SENDERS[(255, 0)]


@pytest.mark.parametrize(
    "name", ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE", "HEARTBEAT", "SYS_STATUS"]
)
def test_native_columns_equal_pymavlink_fields(real_log, real_log_path, name):
    msgs = list(pymavlink_messages(real_log_path, types=name))
    table = real_log.table(name)
    assert len(table) == len(msgs)
    for field in msgs[0].fieldnames:
        ours = table[field]
        theirs = np.array([getattr(m, field) for m in msgs], dtype=ours.dtype)
        np.testing.assert_array_equal(ours, theirs, err_msg=f"{name}.{field}")
    stamps = np.array([m._timestamp for m in msgs])
    np.testing.assert_allclose(table.time_us / 1e6, stamps, rtol=0, atol=1e-6)


def test_decode_all_uses_pymavlink_for_the_rest(real_log_path):
    log = read_tlog(real_log_path, decode_all=True)
    assert set(log.decoded_types) >= set(log.counts)
    text = log.table("STATUSTEXT")
    assert text.decoder == "pymavlink"
    assert len(text) == PYMAVLINK_COUNTS["STATUSTEXT"]
    assert all(isinstance(s, str) for s in text["text"].tolist())
    assert log.table("LOCAL_POSITION_NED").decoder == "native"
    # The native decoder, asked for the same type, agrees with pymavlink.
    native = read_tlog(real_log_path).table("VFR_HUD")
    np.testing.assert_array_equal(native["alt"], log.table("VFR_HUD")["alt"].astype(np.float32))


def test_local_position_is_plausible(real_log):
    lp = real_log.table("LOCAL_POSITION_NED", sysid=1)
    xyz = np.stack([lp["x"], lp["y"], lp["z"]], axis=1)
    assert np.all(np.isfinite(xyz))
    assert np.all(np.abs(xyz[:, :2]) < 100.0)  # a small field, metres from the EKF origin
    assert np.all((xyz[:, 2] > -50.0) & (xyz[:, 2] < 5.0))  # NED: at most 50 m up
    v = np.stack([lp["vx"], lp["vy"], lp["vz"]], axis=1)
    assert np.all(np.linalg.norm(v, axis=1) < 25.0)
    # It flew: the track spans tens of metres and climbs above 10 m.
    assert np.ptp(xyz[:, 0]) > 20 and -xyz[:, 2].min() > 10


def test_vehicle_time_gaps_and_reboot(real_log, real_log_path):
    v = real_log.vehicle(1)
    # Independent: ATTITUDE.time_boot_ms jumps back exactly once (the autopilot rebooted).
    boot = np.array([m.time_boot_ms for m in pymavlink_messages(real_log_path, "ATTITUDE")])
    assert int(np.count_nonzero(np.diff(boot) < -1000)) == v.reboots == 1
    lp = v.local_position
    assert len(lp) == PYMAVLINK_COUNTS["LOCAL_POSITION_NED"]
    assert np.all(np.diff(lp.t) >= 0)
    gaps = [g.duration_s for g in lp.gaps()]
    assert any(65.0 < d < 67.0 for d in gaps), gaps  # the 66 s gap in local position
    # Vehicle time is paced by time_boot_ms: within a boot, steps equal time_boot_ms steps.
    same = np.diff(lp.segment) == 0
    np.testing.assert_allclose(
        np.diff(lp.t)[same], np.diff(lp["time_boot_ms"].astype(float))[same] / 1000, atol=1e-9
    )
    # ...and anchored to the wall clock: never after the stamp, at most a few seconds before.
    delay = (lp.time_us - real_log.start_us) / 1e6 - lp.t
    assert delay.min() >= -1e-9 and delay.max() < 5.0


def test_zero_fixes_are_skipped(real_log):
    gpi = real_log.table("GLOBAL_POSITION_INT", sysid=1)
    zero = int(np.count_nonzero((gpi["lat"] == 0) & (gpi["lon"] == 0)))
    v = real_log.vehicle(1)
    assert zero > 0 and v.zero_fixes == zero
    assert len(v.global_position) == len(gpi) - zero
    assert np.all(np.abs(v.global_position["lat_deg"] + 35.36) < 0.01)  # Canberra field


def test_modes_and_arming_timeline(real_log, real_log_path):
    from pymavlink import mavutil

    hbs = [m for m in pymavlink_messages(real_log_path, "HEARTBEAT") if m.get_srcSystem() == 1]
    names = [mavutil.mode_string_v10(m) for m in hbs]
    armed = [bool(m.base_mode & 0x80) for m in hbs]
    changes = [
        (n, a)
        for i, (n, a) in enumerate(zip(names, armed, strict=True))
        if i == 0 or (n, a) != (names[i - 1], armed[i - 1])
    ]
    v = real_log.vehicle(1)
    assert [(m.mode, m.armed) for m in v.modes] == changes
    flips = sum(1 for i in range(1, len(armed)) if armed[i] != armed[i - 1])
    assert len(v.arm_events) == flips >= 6
    assert {"STABILIZE", "LOITER", "RTL"} <= {m.mode for m in v.modes}


def test_track_in_a_mission_frame(real_log):
    from gcs_ptpf.frames import Geodetic, enu_from_ned

    v = real_log.vehicle(1)
    tr = v.track()
    assert tr.vehicle_origin is not None and tr.vehicle_origin_estimated
    # Default mission origin is the estimated EKF origin, so local samples map (almost) as-is.
    loc = tr.source == tr.SOURCE_LOCAL
    np.testing.assert_allclose(
        tr.enu[loc], enu_from_ned(v.local_position.vector("x", "y", "z")), atol=0.05
    )
    # Where local position is missing, GLOBAL_POSITION_INT fills in, near the same field.
    assert (~loc).any()
    assert np.all(np.abs(tr.enu[~loc, :2]) < 200.0)
    # A mission origin 100 m north moves the whole track 100 m south.
    o = tr.origin
    north = Geodetic(o.lat + 100.0 / 111_000.0, o.lon, o.alt)
    tr2 = v.track(north)
    np.testing.assert_allclose(tr2.enu[:, 1] - tr.enu[:, 1], -100.0 * 111_000.0 / 110_950, atol=1.0)


def test_summary_and_track_figure(real_log_path, tmp_path):
    import json

    from gcs_ptpf.tlog.summary import render_summary, summarise_to_dir

    s = summarise_to_dir(real_log_path, tmp_path / "out")
    on_disk = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert on_disk["records"] == VALID
    assert on_disk["skipped"]["corrupt"] == PYMAVLINK_COUNTS["BAD_DATA"]
    assert on_disk["message_counts"]["LOCAL_POSITION_NED"] == PYMAVLINK_COUNTS["LOCAL_POSITION_NED"]
    assert [x["sysid"] for x in on_disk["systems"]] == [1, 51, 255]
    assert [x["role"] for x in on_disk["systems"]] == ["vehicle", "other", "gcs"]
    (veh,) = on_disk["vehicles"]
    assert veh["reboots"] == 1 and veh["type"] == "MAV_TYPE_QUADROTOR"
    assert max(g["duration_s"] for g in veh["gaps"]["LOCAL_POSITION_NED"]) == pytest.approx(
        66, abs=1
    )
    assert on_disk["start_utc"].startswith("2015-07-05T00:26")
    png = (tmp_path / "out" / "tracks.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    from rich.console import Console

    console = Console(record=True, width=120)
    console.print(render_summary(s))
    text = console.export_text()
    assert "LOCAL_POSITION_NED" in text and "RTL" in text and "1314" in text
