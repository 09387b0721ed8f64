"""Per-vehicle samples: clock segments, pacing, frames, modes, setpoints, gaps."""

from __future__ import annotations

import numpy as np
import pytest
from tlog_helpers import T0_US, LogBuilder, mavlink, simple_flight

from gcs_ptpf.errors import UserError
from gcs_ptpf.frames import Geodetic, enu_from_geodetic, geodetic_from_enu
from gcs_ptpf.mavlink.modes import ARDUCOPTER_MODES, mode_name, px4_mode_name
from gcs_ptpf.tlog import parse_tlog
from gcs_ptpf.tlog.vehicle import build_clock

MISSION = Geodetic(47.397742, 8.545594, 488.0)  # PX4 SITL's default home


def lpn_log(boots_ms, stamps_us, xs=None) -> LogBuilder:
    mav = mavlink(2, 1, 1)
    b = LogBuilder()
    for k, (boot, stamp) in enumerate(zip(boots_ms, stamps_us, strict=True)):
        x = float(k if xs is None else xs[k])
        b.add(
            mav.local_position_ned_encode(int(boot), x, 0.0, -1.0, 0, 0, 0.1).pack(mav), int(stamp)
        )
    return b


def test_bursty_stamps_are_paced_by_boot_time():
    n = 100
    boots = 10_000 + 100 * np.arange(n)  # 10 Hz on the vehicle
    stamps = T0_US + 1_000_000 * (np.arange(n) // 10) + 700_000  # arrive in 1 s bursts
    v = parse_tlog(lpn_log(boots, stamps).data()).vehicle(1)
    lp = v.local_position
    np.testing.assert_allclose(np.diff(lp.t), 0.1, atol=1e-9)
    assert v.reboots == 0
    # Anchored by the least delayed sample: the last of each burst arrives 0.1 s after sending.
    delay = (lp.time_us - v.t0_us) / 1e6 - lp.t
    assert delay.min() == pytest.approx(0.0, abs=1e-9) and delay.max() == pytest.approx(0.9)


def test_reboot_starts_a_new_segment_continuing_from_the_wall_clock():
    boots = np.r_[100_000 + 100 * np.arange(50), 400 + 100 * np.arange(50)]
    stamps = T0_US + np.r_[100_000 * np.arange(50), 20_000_000 + 100_000 * np.arange(50)]
    v = parse_tlog(lpn_log(boots, stamps).data()).vehicle(1)
    assert v.reboots == 1
    s0, s1 = v.segments
    assert s1.boot_ms_start == 400 and s1.t_start == pytest.approx(20.0, abs=1e-6)
    assert s0.t_end == pytest.approx(4.9, abs=1e-6)
    lp = v.local_position
    assert np.all(np.diff(lp.t) > 0)
    assert lp.segment.tolist() == [0] * 50 + [1] * 50
    gaps = lp.gaps()
    assert len(gaps) == 1 and gaps[0].duration_s == pytest.approx(15.1, abs=1e-6)


def test_small_backward_steps_are_jitter_not_reboots():
    boots = np.r_[5000 + 100 * np.arange(20), 6900 - 50, 5000 + 100 * np.arange(20, 40)]
    stamps = T0_US + 100_000 * np.arange(41)
    v = parse_tlog(lpn_log(boots, stamps).data()).vehicle(1, reset_threshold_s=1.0)
    assert v.reboots == 0
    v2 = parse_tlog(lpn_log(boots, stamps).data()).vehicle(1, reset_threshold_s=0.01)
    assert v2.reboots == 1  # the threshold is what decides


def test_clock_never_runs_backwards_across_segments():
    # A reboot whose new anchor would land before the old segment ended is shifted forward.
    clock = build_clock(
        0,
        np.arange(4),
        np.array([1_000_000, 2_000_000, 2_000_001, 2_100_000]),
        np.array([10_000, 11_000, 0, 100]),
    )
    assert len(clock.segments) == 2
    assert clock.segments[1].t_start >= clock.segments[0].t_end
    assert np.all(np.diff(clock.t) >= 0)


def test_global_position_in_the_mission_frame_skipping_zero_fixes():
    rng = np.random.default_rng(1)
    truth = np.cumsum(rng.normal(0, 1.0, (60, 3)), axis=0) + np.array([30.0, -40.0, 15.0])
    lat, lon, alt = geodetic_from_enu(truth, MISSION)
    mav = mavlink(2, 1, 1)
    b = LogBuilder()
    for k in range(3):  # no fix yet
        b.add(mav.global_position_int_encode(900 + k, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav), T0_US + k)
    for k in range(60):
        b.add(
            mav.global_position_int_encode(
                1000 + 200 * k,
                round(lat[k] * 1e7),
                round(lon[k] * 1e7),
                round(alt[k] * 1e3),
                round((alt[k] - MISSION.alt) * 1e3),
                0,
                0,
                0,
                0,
            ).pack(mav),
            T0_US + 1000 + 200_000 * k,
        )
    v = parse_tlog(b.data()).vehicle(1)
    assert v.zero_fixes == 3 and len(v.global_position) == 60
    tr = v.track(MISSION)
    assert np.all(tr.source == tr.SOURCE_GLOBAL)
    np.testing.assert_allclose(tr.enu, truth, atol=0.02)  # 1e-7 deg and mm quantisation


def test_local_position_placed_through_gps_global_origin():
    offset = np.array([30.0, 20.0, 2.0])  # vehicle's EKF origin in the mission frame (ENU)
    vlat, vlon, valt = geodetic_from_enu(offset, MISSION)
    v_origin = Geodetic(float(vlat), float(vlon), float(valt))
    mav = mavlink(2, 1, 1)
    b = LogBuilder()
    la, lo, al = v_origin.to_mavlink()
    b.add(mav.gps_global_origin_encode(la, lo, al, 0).pack(mav), T0_US)
    ned = np.array([[5.0, -3.0, -10.0], [6.0, -2.0, -11.0]])
    for k, (n, e, d) in enumerate(ned):
        b.add(mav.local_position_ned_encode(1000 + k, n, e, d, 0, 0, 0).pack(mav), T0_US + 10 + k)
    v = parse_tlog(b.data()).vehicle(1)
    assert v.origin == Geodetic.from_mavlink(la, lo, al)
    tr = v.track(MISSION)
    assert not tr.vehicle_origin_estimated
    # Expected independently: geodetic point of each sample, then ENU at the mission origin.
    pts = [geodetic_from_enu([e, n, -d], v.origin) for n, e, d in ned]
    want = np.array([enu_from_geodetic(*p, MISSION) for p in pts])
    np.testing.assert_allclose(tr.enu, want, atol=1e-6)


def test_vehicle_origin_estimated_and_gps_fills_local_gaps():
    true_origin_enu = np.array([12.0, -7.0, 1.0])
    o = geodetic_from_enu(true_origin_enu, MISSION)
    v_origin = Geodetic(float(o[0]), float(o[1]), float(o[2]))
    mav = mavlink(2, 1, 1)
    b = LogBuilder()
    for k in range(200):  # 10 Hz; local position missing for k in [80, 120)
        boot = 1000 + 100 * k
        ned = np.array([0.1 * k, 0.05 * k, -5.0])
        enu = np.array([ned[1], ned[0], -ned[2]])
        lat, lon, alt = geodetic_from_enu(enu, v_origin)
        stamp = T0_US + 100_000 * k
        b.add(
            mav.global_position_int_encode(
                boot,
                round(float(lat) * 1e7),
                round(float(lon) * 1e7),
                round(float(alt) * 1e3),
                5000,
                0,
                0,
                0,
                0,
            ).pack(mav),
            stamp,
        )
        if not 80 <= k < 120:
            b.add(mav.local_position_ned_encode(boot, *ned, 0, 0, 0).pack(mav), stamp + 5)
    v = parse_tlog(b.data()).vehicle(1)
    est = v.estimate_vehicle_origin(MISSION)
    np.testing.assert_allclose(
        enu_from_geodetic(est.lat, est.lon, est.alt, MISSION), true_origin_enu, atol=0.02
    )
    tr = v.track(MISSION)
    assert tr.vehicle_origin_estimated
    filled = tr.t[tr.source == tr.SOURCE_GLOBAL]
    # Local samples stop at 7.9 s and resume at 12.0 s; the threshold is max(1 s, 5 x 0.1 s), so
    # global samples more than half of it (0.5 s) from any local one fill in: 8.5 .. 11.4 s.
    np.testing.assert_allclose(filled, 8.5 + 0.1 * np.arange(30), atol=1e-6)
    # Both sources land on the true path in the mission frame (GPS quantisation ~1 cm).
    k = np.round(tr.t / 0.1)
    truth = true_origin_enu + np.stack([0.05 * k, 0.1 * k, np.full(len(k), 5.0)], axis=1)
    np.testing.assert_allclose(tr.enu, truth, atol=0.03)


def test_modes_arming_and_setpoints():
    b = simple_flight(40, sysid=2)
    mav = mavlink(2, 2, 1)
    b.add(
        mav.heartbeat_encode(2, 12, 0x1C, 3 << 16, 3).pack(mav), T0_US + 4_500_000
    )  # POSCTL, disarmed
    log = parse_tlog(b.data())
    v = log.vehicle(2)
    assert [(m.mode, m.armed) for m in v.modes] == [("OFFBOARD", True), ("POSCTL", False)]
    assert v.arm_events == [(pytest.approx(v.modes[1].t), False)]
    sp = v.setpoints
    assert len(sp) == 40 and np.all(np.diff(sp.t) > 0)
    np.testing.assert_allclose(sp.t, (sp.time_us - log.start_us) / 1e6)  # timed when sent
    assert log.vehicle(2).autopilot == 12 and v.mav_type == 2
    with pytest.raises(UserError, match="no system 9"):
        log.vehicle(9)


def test_record_times_cover_every_record_of_the_system():
    log = parse_tlog(simple_flight(30, sysid=3).data())
    v = log.vehicle(3)
    rec, t = v.record_times()
    assert rec.tolist() == np.flatnonzero(log.frames.sysid == 3).tolist()
    lp = v.local_position
    np.testing.assert_array_equal(t[np.searchsorted(rec, lp.record)], lp.t)


def test_mode_names_agree_with_pymavlink():
    from pymavlink import mavutil

    for number, name in ARDUCOPTER_MODES.items():
        if number in mavutil.mode_mapping_acm:
            assert mavutil.mode_mapping_acm[number] == name
    for main, sub in [
        (1, 0),
        (2, 0),
        (3, 0),
        (5, 0),
        (6, 0),
        (7, 0),
        (4, 2),
        (4, 3),
        (4, 4),
        (4, 5),
        (4, 6),
    ]:
        custom = main << 16 | sub << 24
        assert px4_mode_name(custom) == mavutil.interpret_px4_mode(0, custom)
    assert mode_name(3, 2, 0x81, 5) == "LOITER"
    assert mode_name(3, 1, 0x81, 10) == mavutil.mode_mapping_bynumber(1)[10]  # ArduPlane AUTO
    assert mode_name(3, 2, 0x80, 5).startswith("Mode(")  # custom mode not enabled
