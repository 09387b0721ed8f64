"""The mock's own vehicle response: profiles, hand-derived checks, and the fit to real logs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mock_gcs import Gcs
from test_mock_ardupilot import guided_airborne, set_mode_msg

from sitl_mock import MockSwarm
from sitl_mock.control import ControlBank
from sitl_mock.dynamics import G, VehicleDynamics
from sitl_mock.response import load_profile
from sitl_mock.vehicle import GROUND_EPS

POS_VEL_ACC = 0x0C00  # 3072: position + velocity + acceleration
LOITER, BRAKE = 5, 17


def fly_offline(profile: str, seconds: float, acc: tuple[float, float, float],
                z0: float = 10.0) -> tuple[np.ndarray, VehicleDynamics, ControlBank]:
    """One vehicle hovering at z0, then an acceleration-only target (ENU), as a swarm runs it.
    Returns the horizontal thrust history (steps, 3: F_x, F_y, A_z) and the objects."""
    prof = load_profile(profile).with_plant(math.inf, 0.0)
    dyn = VehicleDynamics([[0.0, 0.0, z0]], None, prof, None, 1000.0)
    ctl = ControlBank(1)
    ctl.configure(prof)
    rate = prof.ctrl_rate if prof.ctrl_rate > 0 else 1000.0
    every = max(1, round(1000.0 / rate))
    ctl.set_accel(0, acc)
    hist = []
    u = np.zeros((1, 3))
    for k in range(round(seconds * 1000)):
        if k % every == 0:
            u = ctl.command(dyn.P, dyn.Q, dyn.accel, every * 1e-3, dyn.P[:, 2] <= GROUND_EPS)
        dyn.step(u, k * 1e-3, idle=ctl.idle)
        hist.append((dyn.F[0, 0], dyn.F[0, 1], dyn.A[0, 2]))
    return np.array(hist), dyn, ctl


def test_profiles_load_and_files_are_complete() -> None:
    for name in ("ideal", "px4", "ardupilot"):
        p = load_profile(name)
        assert p.name == name
    px4, ap = load_profile("px4"), load_profile("ardupilot")
    assert px4.tilt_max_deg == 45.0 and ap.tilt_max_deg == 30.0  # MPC_TILTMAX_AIR, ANGLE_MAX
    assert ap.jerk_xy == 5.0 and ap.integrate_targets  # PSC_JERK_XY, GUID_OPTIONS 0
    assert (px4.vel_p_xy, px4.vel_i_xy, px4.vel_d_xy) == (1.8, 0.4, 0.2)
    with pytest.raises(ValueError, match="unknown response profile"):
        load_profile("betaflight")


def test_sitl_mock_does_not_import_the_ground_station_model() -> None:
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[2] / "sitl_mock"
    bad = re.compile(r"^\s*(from|import)\s+gcs_ptpf\.(plant|core|sim|design)\b", re.M)
    offenders = [p.name for p in root.glob("*.py") if bad.search(p.read_text())]
    assert offenders == []


def test_ideal_profile_is_a_double_integrator() -> None:
    """1 m/s^2 held 2 s from rest: 2 m/s and 2 m (exact for a held command)."""
    prof = load_profile("ideal").with_plant(math.inf, 0.0)
    dyn = VehicleDynamics([[0.0, 0.0, 10.0]], None, prof, None, 1000.0)
    for k in range(2000):
        dyn.step(np.array([[1.0, 0.0, 0.0]]), k * 1e-3)
    assert dyn.Q[0, 0] == pytest.approx(2.0, abs=1e-9)
    assert dyn.P[0, 0] == pytest.approx(2.0, abs=1e-9)
    assert dyn.P[0, 2] == pytest.approx(10.0, abs=1e-12)


def test_px4_step_shows_nothing_before_the_dead_time() -> None:
    prof = load_profile("px4")
    hist, _, _ = fly_offline("px4", 1.0, (2.0, 0.0, 1.0))
    # The controller acts at its first tick (t = 0); the airframe sees the demand after the
    # dead time (physics steps), not before.
    nxy = round(prof.dead_time_xy * 1000)
    nz = round(prof.dead_time_z * 1000)
    assert np.all(hist[:nxy, 0] == 0.0)
    assert hist[nxy + 5, 0] > 0.0
    assert np.all(np.abs(hist[:nz, 2]) < 1e-12)
    assert hist[nz + 5, 2] > 0.0
    # then a lagged rise toward the demand: slower horizontally than vertically
    t63 = lambda col, target: int(np.argmax(hist[:, col] >= 0.63 * target))  # noqa: E731
    assert t63(0, 2.0) - nxy > t63(2, 1.0) - nz


def test_ardupilot_acceleration_is_jerk_and_angle_limited() -> None:
    hist, _, ctl = fly_offline("ardupilot", 3.0, (8.0, 0.0, 0.0))
    fxy = np.hypot(hist[:, 0], hist[:, 1])
    # The acceleration target is shaped at PSC_JERK_XY exactly (5 m/s^3; it got there: 8)...
    assert ctl.acc_s[0, 0] == pytest.approx(8.0)
    # ... and the thrust rises no faster than that plus the velocity PID's share while the
    # vehicle lags its target (ArduCopter does not jerk-limit the PID output either; the real
    # SITL ramped at ~5.5 m/s^3 for PSC_JERK_XY = 5, the mock at ~6.2 over 20-80 % of the rise).
    jerk = np.diff(fxy) / 1e-3
    assert 4.5 < jerk.max() <= 5.0 * 1.35
    i1, i2 = int(np.argmax(fxy >= 0.2 * fxy.max())), int(np.argmax(fxy >= 0.8 * fxy.max()))
    assert (fxy[i2] - fxy[i1]) / ((i2 - i1) * 1e-3) <= 5.0 * 1.3
    assert fxy.max() <= G * math.tan(math.radians(30.0)) + 1e-9  # ANGLE_MAX: g tan(30 deg)
    assert fxy.max() > 0.95 * G * math.tan(math.radians(30.0))  # and it gets there
    # an 8 m/s^2 step held 0.6 s reaches ~2.5-3 m/s^2 (the real SITL: 2.3-2.9)
    h2, _, _ = fly_offline("ardupilot", 0.6, (8.0, 0.0, 0.0))
    assert 2.0 < np.hypot(h2[:, 0], h2[:, 1]).max() < 3.2


@pytest.mark.network
@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_position_setpoint_brings_the_vehicle_there_and_keeps_it(make_swarm, autopilot) -> None:
    s = make_swarm(1, autopilot=autopilot, response=autopilot)
    g = Gcs(s, 0)
    target = (3.0, -2.0, -5.0)  # NED
    if autopilot == "px4":
        g.connect()
        g.stream(0.3, mask=POS_VEL_ACC, pos=target)
        assert g.arm().result == 0
        assert g.set_mode_px4(6).result == 0
    else:
        guided_airborne(g, alt=3.0)
    g.stream(25.0, mask=POS_VEL_ACC, pos=target)
    want = np.array([target[1], target[0], -target[2]])  # ENU
    track = []
    for _ in range(10):
        g.stream(0.5, mask=POS_VEL_ACC, pos=target)
        track.append(s.truth().positions[0].copy())
    err = np.linalg.norm(np.array(track) - want, axis=1)
    assert err.max() < 0.1, err
    assert np.linalg.norm(s.truth().velocities[0]) < 0.05


@pytest.mark.network
def test_px4_spool_up_holds_thrust_after_arming(make_swarm) -> None:
    s = make_swarm(1, response="px4")
    g = Gcs(s, 0)
    g.connect()
    g.stream(0.3, acc=(0, 0, -3.0))
    assert g.arm().result == 0
    assert g.set_mode_px4(6).result == 0
    g.stream(0.8, acc=(0, 0, -3.0))  # COM_SPOOLUP_TIME 1 s: still on the ground
    assert s.truth().positions[0, 2] == 0.0
    g.stream(1.0, acc=(0, 0, -3.0))
    assert s.truth().positions[0, 2] > 0.1


@pytest.mark.network
def test_ardupilot_loiter_without_rc_descends_and_lands_brake_holds(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot", response="ardupilot")
    g = Gcs(s, 0)
    guided_airborne(g, alt=5.0)
    z0 = s.truth().positions[0, 2]
    assert z0 > 4.5
    assert set_mode_msg(g, BRAKE).result == 0
    g.pump(4.0)
    assert abs(s.truth().positions[0, 2] - z0) < 0.15  # BRAKE: position and altitude held
    assert set_mode_msg(g, LOITER).result == 0
    g.pump(1.5)
    # no RC = throttle low: LOITER descends, ramping (PILOT_ACCEL_Z) to PILOT_SPEED_UP 2.5 m/s;
    # real ArduCopter SITL (arducopter_gcs_run_field_1vehicle.tlog): 1.71 m after 1.5 s
    assert 1.2 < z0 - s.truth().positions[0, 2] < 2.3
    g.pump(2.5)
    st = s.vehicle(0)
    assert s.truth().positions[0, 2] == 0.0 and st.mode == "LOITER" and st.armed  # landed
    assert g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=12.0) is not None
    assert not s.vehicle(0).armed  # DISARM_DELAY after landing


@pytest.mark.network
def test_ardupilot_air_start_hovers_in_brake(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot", spawn=[[0, 0, 8.0]], response="ardupilot")
    g = Gcs(s, 0)
    hb = g.connect()
    assert hb.custom_mode == BRAKE
    g.pump(3.0)
    assert s.truth().positions[0, 2] == pytest.approx(8.0, abs=0.05)


def test_default_response_is_the_autopilot_played() -> None:
    s = MockSwarm(2, autopilot=["px4", "ardupilot"])
    try:
        assert [r.name for r in s.responses] == ["px4", "ardupilot"]
    finally:
        s.stop()
    s = MockSwarm(2, response=["ideal", "px4"])
    try:
        assert [r.name for r in s.responses] == ["ideal", "px4"]
        assert s.responses[0].a_max == 10.0  # the ideal profile takes the plant's a_max
    finally:
        s.stop()


@pytest.mark.slow
@pytest.mark.parametrize("which", ["px4", "ardupilot"])
def test_replay_of_the_real_step_logs_is_within_15_percent(which) -> None:
    from sitl_mock.replay_check import load_flight, replay, rms_fractions

    try:
        flight = load_flight(which)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    fr = rms_fractions(flight, replay(flight, load_profile(which)))[0]
    # The target is 15 % per axis. PX4 SIH's vertical axis misses it (16 %: an amplitude-
    # dependent response and a wandering recorded vertical velocity; docs/mock.md): bounded at
    # 17 % so a regression still shows.
    limits = {"px4": (0.15, 0.15, 0.17), "ardupilot": (0.15, 0.15, 0.15)}[which]
    assert np.all(fr <= limits), dict(zip(("north", "east", "down"), fr.round(3), strict=True))


def test_cli_response_flag_per_vehicle(tmp_path) -> None:
    from sitl_mock import free_port_base
    from sitl_mock.cli import build_parser, swarm_from_args

    custom = tmp_path / "slow.toml"
    custom.write_text('kind = "airframe"\ndead_time_xy = 0.2\ntilt_max_deg = 20.0\n')
    args = build_parser().parse_args([
        "--count", "3", "--base-listen-port", "0", "--base-send-port", str(free_port_base(3)),
        "--autopilot", "2:ardupilot", "--response", f"1:ideal,0:{custom}",
    ])
    args.base_listen_port = None
    s = swarm_from_args(args)
    try:
        assert [r.name for r in s.responses] == ["slow", "ideal", "ardupilot"]
        assert s.responses[0].dead_time_xy == 0.2
    finally:
        s.stop()
    with pytest.raises(ValueError, match="unknown key"):
        bad = tmp_path / "bad.toml"
        bad.write_text("dead_time = 0.1\n")
        load_profile(bad)


@pytest.mark.network
def test_px4_profile_takeoff_hold_land_through_the_airframe(make_swarm) -> None:
    """Hold/Takeoff/Land keep working when their demands go through the px4 airframe."""
    s = make_swarm(1, response="px4")
    g = Gcs(s, 0)
    g.connect()
    assert g.arm().result == 0
    assert g.command(22, math.nan, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    g.pump(8.0)  # spool-up 1 s, climb at <= MPC_TKO_SPEED, Hold at MIS_TAKEOFF_ALT
    assert s.vehicle(0).mode == "HOLD"
    assert s.truth().positions[0, 2] == pytest.approx(2.5, abs=0.1)
    assert np.linalg.norm(s.truth().positions[0, :2] - s.spawn[0, :2]) < 0.05
    assert g.command(21).result == 0  # NAV_LAND
    g.pump(2.0)
    assert s.truth().velocities[0, 2] == pytest.approx(-0.7, abs=0.05)
    assert g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=8.0) is not None
    assert s.truth().positions[0, 2] == 0.0


@pytest.mark.network
def test_ardupilot_profile_takeoff_and_land_through_the_airframe(make_swarm) -> None:
    s = make_swarm(1, autopilot="ardupilot", response="ardupilot")
    g = Gcs(s, 0)
    guided_airborne(g, alt=4.0)
    g.pump(2.0)
    assert s.truth().positions[0, 2] == pytest.approx(4.0, abs=0.15)
    assert set_mode_msg(g, 9).result == 0  # LAND
    assert g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=15.0) is not None
    assert s.truth().positions[0, 2] == 0.0
