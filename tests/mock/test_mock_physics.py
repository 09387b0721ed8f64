"""Physics options (saturation, lag, disturbances, ground), RTL, speedup, and the pure vehicle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mock_gcs import Gcs, offboard_airborne

from gcs_ptpf.disturbance import GustDisturbance, PaperDisturbance
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.plant import Plant, PlantParams
from sitl_mock.control import ControlBank
from sitl_mock.vehicle import (
    ACCEPTED,
    TEMPORARILY_REJECTED,
    Kin,
    MockVehicle,
    WatchBank,
    decode_px4_setpoint,
)
from sitl_mock.wire import SetpointFields


@pytest.mark.network
def test_acceleration_is_saturated_at_a_max(make_swarm) -> None:
    s = make_swarm(1, plant=PlantParams(a_max=4.0))
    g = Gcs(s, 0)
    offboard_airborne(g)
    v0 = s.truth().velocities[0].copy()
    g.stream(1.0, acc=(6.0, 8.0, 0.0))  # |a| = 10 > 4: scaled to 4, direction kept
    dv = s.truth().velocities[0] - v0
    assert (dv[1], dv[0]) == pytest.approx((2.4, 3.2), abs=1e-6)  # north, east


@pytest.mark.network
def test_first_order_lag_between_command_and_acceleration(make_swarm) -> None:
    tau = 0.2
    s = make_swarm(1, spawn=[[0, 0, 10.0]], plant=PlantParams(a_max=10.0, lag=tau))
    g = Gcs(s, 0)  # an air start: armed, hovering in Hold at 10 m
    g.connect()
    g.stream(0.5, acc=(0, 0, 0))
    assert g.set_mode_px4(6).result == 0
    g.stream(2.0, acc=(0, 0, 0))  # the lag state settles at zero
    v0 = s.truth().velocities[0, 1]
    T = 1.0
    g.stream(T, acc=(1.0, 0, 0))
    v = s.truth().velocities[0, 1] - v0
    assert v == pytest.approx(T - tau * (1 - math.exp(-T / tau)), abs=2e-3)  # 0.8013, not 1
    assert s.truth().accelerations[0, 1] == pytest.approx(1 - math.exp(-T / tau), abs=2e-3)


@pytest.mark.network
def test_paper_disturbance_acts_on_a_hovering_vehicle(make_swarm) -> None:
    """Zero commanded acceleration in the air: the motion is the integral of d_i(t) (43)."""
    s = make_swarm(2, disturbance="paper")
    g = Gcs(s, 1)
    offboard_airborne(g, climb=5.0)
    tr0 = s.truth()
    g.stream(2.0, acc=(0, 0, 0))
    tr1 = s.truth()
    # the same model integrated offline from the same state and time (vehicle number i = 2)
    ref = Plant(tr0.positions[1:2], tr0.velocities[1:2], PlantParams(a_max=10.0),
                PaperDisturbance(1, indices=np.array([2.0])))
    h = 1e-3
    for k in range(round(2.0 / h)):
        ref.step(np.zeros((1, 3)), tr0.t + k * h, h)
    assert np.allclose(tr1.positions[1], ref.P[0], atol=1e-6)
    assert np.allclose(tr1.velocities[1], ref.Q[0], atol=1e-6)
    assert np.linalg.norm(tr1.velocities[1] - tr0.velocities[1]) > 0.3  # it really moved
    # disarmed vehicle 0 sits (d_z < g): no velocity, no height. The Plant advances P before
    # applying ground contact, so d_xy still creeps it by d dt^2 / 2 per step (< 1 mm here).
    assert np.all(tr1.velocities[0] == 0.0) and tr1.positions[0, 2] == 0.0
    assert np.linalg.norm(tr1.positions[0] - tr0.positions[0]) < 2e-3


def test_gusts_are_seeded_and_bounded(make_swarm) -> None:
    a = make_swarm(3, disturbance="gusts", disturbance_params={"amplitude": 0.8}, seed=5)
    b = make_swarm(3, disturbance="gusts", disturbance_params={"amplitude": 0.8}, seed=5)
    c = make_swarm(3, disturbance="gusts", disturbance_params={"amplitude": 0.8}, seed=6)
    assert isinstance(a.disturbance, GustDisturbance)
    ts = np.linspace(0, 30, 301)
    da, db, dc = (x.disturbance(ts) for x in (a, b, c))
    assert np.array_equal(da, db) and not np.allclose(da, dc)
    assert np.max(np.abs(da)) <= 0.8 + 1e-12


@pytest.mark.network
def test_return_to_launch(make_swarm) -> None:
    s = make_swarm(1, params={"RTL_RETURN_ALT": 6.0})
    g = Gcs(s, 0)
    offboard_airborne(g)
    g.stream(3.0, acc=(1.0, 0.5, 0))
    g.stream(2.0, acc=(0, 0, 0))
    far = s.truth().positions[0, :2].copy()
    assert np.linalg.norm(far - s.spawn[0, :2]) > 8.0
    assert g.command(20).result == 0  # NAV_RETURN_TO_LAUNCH
    track: list[np.ndarray] = []
    disarm = g.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=40.0,
                    each=lambda: track.append(s.truth().positions[0].copy()))
    z = np.array([q[2] for q in track])
    assert z.max() == pytest.approx(6.0, abs=0.15)  # climbed to RTL_RETURN_ALT
    top = int(np.argmax(z > 5.8))
    assert np.linalg.norm(track[top][:2] - far) < 3.0  # climbed first (it was coasting)
    assert disarm is not None
    p = s.truth().positions[0]
    assert p[2] == 0.0 and np.linalg.norm(p[:2] - s.spawn[0, :2]) < 0.35  # back home


@pytest.mark.parametrize(("speedup", "expected"), [(50.0, 5.0), (1.0, 0.1)])
def test_speedup_runs_simulated_time_faster(make_swarm, monkeypatch, speedup: float,
                                            expected: float) -> None:
    """The loop's pacing: 0.1 s of (fake) wall time is 0.1 s x speedup of simulated time, in
    whole physics steps (speedup 1 is the negative control). A fake clock, so the machine's
    load cannot decide it (the real-time behaviour is measured by benchmarks/bench_mock.py)."""
    import types

    import sitl_mock.swarm as swarm_mod

    wall = [1000.0]
    monkeypatch.setattr(swarm_mod, "time", types.SimpleNamespace(perf_counter=lambda: wall[0]))
    s = make_swarm(1, speedup=speedup)
    s._reanchor()
    wall[0] += 0.1
    for _ in range(1000):  # each call advances at most MAX_BATCH of simulated time
        s._step_to_now()
        if s.lag < s.h:
            break
    assert s.sim_time == pytest.approx(expected, abs=1e-9)
    assert s.slips == 0


def test_air_start_hovers_in_hold(make_swarm) -> None:
    s = make_swarm(2, spawn=[[0, 0, 0], [5, 0, 4.0]])
    v = s.vehicle(1)
    assert v.armed and v.mode == "HOLD" and v.local_position == (0.0, 0.0, 0.0)
    s.advance(3.0)
    assert s.truth().positions[1] == pytest.approx([5, 0, 4.0], abs=1e-9)
    assert not s.vehicle(0).armed


# --- the state machine without sockets --------------------------------------------------------


def sp(mask: int, frame: int = 1, **kw: float) -> SetpointFields:
    f = dict(x=0.0, y=0.0, z=0.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0,
             yaw_rate=0.0)
    f.update(kw)
    return SetpointFields(255, 190, 0, f["x"], f["y"], f["z"], f["vx"], f["vy"], f["vz"],
                          f["afx"], f["afy"], f["afz"], f["yaw"], f["yaw_rate"], mask, 1, 1, frame)


def test_px4_setpoint_decoding() -> None:
    d = decode_px4_setpoint(sp(3135, afx=1.0, afz=-2.0), yaw=0.0)
    assert not isinstance(d, str) and d.accel_only and d.acc == (1.0, 0.0, -2.0)
    d = decode_px4_setpoint(sp(1087, afy=1.0), 0.0)
    assert not isinstance(d, str) and d.accel_only and d.yaw_rate == 0.0
    d = decode_px4_setpoint(sp(0x0DC7, vx=2.0), 0.0)
    assert not isinstance(d, str) and d.vel == (2.0, 0.0, 0.0) and math.isnan(d.pos[0])
    d = decode_px4_setpoint(sp(0x0DF8, x=1.0, y=2.0, z=-3.0), 0.0)
    assert not isinstance(d, str) and d.pos == (1.0, 2.0, -3.0) and math.isnan(d.acc[2])
    d = decode_px4_setpoint(sp(0x0C3F, frame=8, afx=1.0), yaw=math.pi / 2)  # body: forward=east
    assert not isinstance(d, str) and d.acc == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert decode_px4_setpoint(sp(0x0DF8, frame=8, x=1.0), 0.0) == "empty"  # body position
    assert decode_px4_setpoint(sp(3135, frame=4), 0.0) == "bad_frame"
    assert decode_px4_setpoint(sp(3135 | 512), 0.0) == "force"
    assert decode_px4_setpoint(sp(3135, afx=math.nan), 0.0) == "nan"
    assert decode_px4_setpoint(sp(3135, afy=math.inf), 0.0) == "nan"
    assert decode_px4_setpoint(sp(3135, afx=500.0), 0.0) == "huge"
    assert not isinstance(decode_px4_setpoint(sp(3135, x=math.nan), 0.0), str)  # ignored field


def test_vehicle_state_machine_without_sockets() -> None:
    ctl, watch = ControlBank(1), WatchBank(1)
    v = MockVehicle(0, 1, np.zeros(3), ctl, watch, Geodetic(47.0, 8.0, 500.0))
    ground = Kin(np.zeros(3), np.zeros(3), True, 0.0)
    assert v.request_mode("OFFBOARD", 0.0, ground) == TEMPORARILY_REJECTED
    assert v.handle_setpoint(sp(3135, afz=-1.0), 0.1, ground) == "accepted"
    assert v.request_mode("OFFBOARD", 0.5, ground) == ACCEPTED
    assert v.cmd_arm_disarm((1.0, 0.0) + (0.0,) * 5, 0.5, ground) == ACCEPTED
    assert ctl.accel_only[0] and ctl.acc[0, 2] == 1.0  # NED afz = -1 is ENU up +1
    u = ctl.command(np.zeros((1, 3)), np.zeros((1, 3)))
    assert u[0].tolist() == [0.0, 0.0, 1.0]
    assert watch.timeout_active[0]
    # the vectorised watch flags the vehicle once its stream is older than COM_OF_LOSS_T
    air = Kin(np.array([0, 0, 3.0]), np.zeros(3), False, 0.0)
    assert watch.due(1.05, np.array([False])).tolist() == [0]  # ground contact changed
    v.supervise(1.05, air)
    assert v.mode == "OFFBOARD"
    assert watch.due(1.2, np.array([False])).tolist() == [0]  # stream lost
    v.supervise(1.2, air)
    assert v.mode == "HOLD" and v.counters.failsafes == 1 and ctl.brake[0]
    assert v.cmd_arm_disarm((0.0, 0.0) + (0.0,) * 5, 1.3, air) == TEMPORARILY_REJECTED
