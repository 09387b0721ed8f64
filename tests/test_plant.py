"""The vehicles' dynamics (1): gcs_ptpf/plant.py (and the disturbance models it integrates)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_ptpf.disturbance import GustDisturbance, NoDisturbance, PaperDisturbance, make_disturbance
from gcs_ptpf.plant import Plant, PlantParams, saturate_norm


def _pair(params: PlantParams, dist=None, seed: int = 0) -> tuple[Plant, Plant, np.ndarray]:
    rng = np.random.default_rng(seed)
    P0 = rng.uniform(-5, 5, (6, 3)) + np.array([0.0, 0.0, 20.0])
    Q0 = rng.normal(size=(6, 3))
    A0 = rng.normal(size=(6, 3)) if params.lag > 0 else np.zeros((6, 3))
    a, b = Plant(P0, Q0, params, dist), Plant(P0, Q0, params, dist)
    a.A[:] = A0
    b.A[:] = A0
    return a, b, rng.normal(size=(6, 3)) * 4


@pytest.mark.parametrize("lag", [0.0, 0.05])
@pytest.mark.parametrize("disturbed", [False, True])
@pytest.mark.parametrize("n", [1, 20, 1000])
def test_hold_equals_n_steps(lag: float, disturbed: bool, n: int) -> None:
    dist = PaperDisturbance(6) if disturbed else None
    stepped, held, u = _pair(PlantParams(lag=lag), dist)
    h, t0 = 1e-3, 1.234
    for k in range(n):
        stepped.step(u, t0 + k * h, h)
    held.hold(u, t0, h, n)
    np.testing.assert_allclose(held.P, stepped.P, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(held.Q, stepped.Q, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(held.A, stepped.A, rtol=0, atol=1e-12)


def test_hold_uses_precomputed_increments() -> None:
    stepped, held, u = _pair(PlantParams(lag=0.05), PaperDisturbance(6))
    inc = held.disturbance_increments(0.5, 1e-3, 20)
    held.hold(u, 0.5, 1e-3, 20, increments=inc)
    for k in range(20):
        stepped.step(u, 0.5 + k * 1e-3, 1e-3)
    np.testing.assert_allclose(held.P, stepped.P, atol=1e-12)
    np.testing.assert_allclose(held.Q, stepped.Q, atol=1e-12)


def test_constant_acceleration_from_rest_is_exact() -> None:
    # a = 1 m/s^2 for 2 s: v = a t = 2 m/s, x = a t^2 / 2 = 2 m (exact for a held command)
    for advance in ("step", "hold"):
        p = Plant(np.zeros((1, 3)))
        u = np.array([[1.0, 0.0, 0.0]])
        if advance == "step":
            for k in range(2000):
                p.step(u, k * 1e-3, 1e-3)
        else:
            p.hold(u, 0.0, 1e-3, 2000)
        np.testing.assert_allclose(p.Q, [[2.0, 0.0, 0.0]], rtol=1e-13)
        np.testing.assert_allclose(p.P, [[2.0, 0.0, 0.0]], rtol=1e-13)


def test_one_big_step_is_exact_too() -> None:
    p = Plant(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]))
    p.step(np.array([[0.0, 0.0, 3.0]]), 0.0, 2.0)
    # x = v0 t + a t^2 / 2: (0, 2, 6); v = (0, 1, 6)
    np.testing.assert_allclose(p.P, [[0.0, 2.0, 6.0]])
    np.testing.assert_allclose(p.Q, [[0.0, 1.0, 6.0]])


def test_first_order_lag_response() -> None:
    # da/dt = (u - a)/tau from a = 0: a(t) = u (1 - e^{-t/tau}),
    # v(t) = u (t - tau (1 - e^{-t/tau})), x(t) = u (t^2/2 - tau t + tau^2 (1 - e^{-t/tau}))
    tau, u = 0.05, 2.0
    p = Plant(np.zeros((1, 3)), params=PlantParams(lag=tau))
    h, t = 1e-3, 0.0
    for k in range(300):
        p.step(np.array([[u, 0.0, 0.0]]), t, h)
        t = (k + 1) * h
        if k + 1 in (10, 50, 100, 300):
            e = math.exp(-t / tau)
            assert p.A[0, 0] == pytest.approx(u * (1 - e), rel=1e-12)
            assert p.Q[0, 0] == pytest.approx(u * (t - tau * (1 - e)), rel=1e-11)
            assert p.P[0, 0] == pytest.approx(u * (t * t / 2 - tau * t + tau * tau * (1 - e)), rel=1e-10)
    # one time constant: 63.2 % of the command
    q = Plant(np.zeros((1, 3)), params=PlantParams(lag=tau))
    q.hold(np.array([[u, 0.0, 0.0]]), 0.0, 1e-3, 50)
    assert q.A[0, 0] == pytest.approx(u * (1 - math.exp(-1)), rel=1e-12)


def test_command_is_saturated_at_a_max_keeping_direction() -> None:
    p = Plant(np.zeros((2, 3)) + np.array([0, 0, 10.0]), params=PlantParams(a_max=10.0))
    u = np.array([[30.0, 40.0, 0.0], [3.0, 4.0, 0.0]])  # |u| = 50 and 5
    p.hold(u, 0.0, 1e-3, 1000)
    np.testing.assert_allclose(p.Q, [[6.0, 8.0, 0.0], [3.0, 4.0, 0.0]], rtol=1e-12)
    np.testing.assert_allclose(p.A, [[6.0, 8.0, 0.0], [3.0, 4.0, 0.0]], rtol=1e-12)


def test_non_finite_command_is_not_integrated() -> None:
    p = Plant(np.zeros((1, 3)) + np.array([0, 0, 10.0]), params=PlantParams(a_max=10.0))
    p.step(np.array([[np.nan, 1.0, np.inf]]), 0.0, 1.0)
    assert np.all(np.isfinite(p.P)) and np.all(np.isfinite(p.Q))
    np.testing.assert_allclose(p.Q, [[0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(saturate_norm(np.array([[np.nan, 0, 0]]), 1.0), 0.0)


@settings(max_examples=100, deadline=None)
@given(u=st.tuples(*[st.floats(-100, 100)] * 3), a_max=st.floats(0.5, 20.0))
def test_applied_acceleration_never_exceeds_a_max(u, a_max: float) -> None:
    p = Plant(np.array([[0.0, 0.0, 50.0]]), params=PlantParams(a_max=a_max))
    p.step(np.array([u]), 0.0, 0.01)
    assert np.linalg.norm(p.A[0]) <= a_max * (1 + 1e-12)


def test_vehicle_on_the_ground_pushed_down_stays_put() -> None:
    for lag in (0.0, 0.05):
        p = Plant(np.array([[1.0, 2.0, 0.0]]), np.array([[0.5, -0.3, 0.0]]),
                  PlantParams(lag=lag, ground=True))
        u = np.array([[0.0, 0.0, -5.0]])
        for k in range(500):
            p.step(u, k * 1e-3, 1e-3)
        np.testing.assert_array_equal(p.P[0, 2], 0.0)
        np.testing.assert_array_equal(p.Q, 0.0)  # resting: friction stops all motion
        p2 = Plant(np.array([[1.0, 2.0, 0.0]]), None, PlantParams(lag=lag, ground=True))
        p2.hold(u, 0.0, 1e-3, 500)
        np.testing.assert_array_equal(p2.P, [[1.0, 2.0, 0.0]])
        np.testing.assert_array_equal(p2.Q, 0.0)


def test_falling_vehicle_stops_at_the_ground() -> None:
    p = Plant(np.array([[0.0, 0.0, 0.5]]), np.array([[0.0, 0.0, -2.0]]), PlantParams(ground=True))
    p.hold(np.zeros((1, 3)), 0.0, 1e-3, 1000)
    assert p.P[0, 2] == 0.0
    assert p.Q[0, 2] >= 0.0


def test_vehicle_lifts_off_the_ground() -> None:
    # u_z = 2 for 1 s from the ground: z = 1 m, vz = 2 m/s (no gravity: kinematic command)
    p = Plant(np.zeros((1, 3)), params=PlantParams(ground=True))
    p.hold(np.array([[0.0, 0.0, 2.0]]), 0.0, 1e-3, 1000)
    np.testing.assert_allclose(p.P, [[0.0, 0.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(p.Q, [[0.0, 0.0, 2.0]], atol=1e-12)


def test_ground_hold_matches_steps_near_the_ground() -> None:
    params = PlantParams(lag=0.05, ground=True)
    P0 = np.array([[0.0, 0.0, 0.05], [1.0, 0.0, 30.0]])
    Q0 = np.array([[0.2, 0.0, -0.5], [0.0, 1.0, 0.0]])
    u = np.array([[0.0, 1.0, -3.0], [1.0, 0.0, 0.0]])
    a, b = Plant(P0, Q0, params, PaperDisturbance(2)), Plant(P0, Q0, params, PaperDisturbance(2))
    for k in range(200):
        a.step(u, 3.0 + k * 1e-3, 1e-3)
    b.hold(u, 3.0, 1e-3, 200)
    np.testing.assert_allclose(b.P, a.P, atol=1e-12)
    np.testing.assert_allclose(b.Q, a.Q, atol=1e-12)


@pytest.mark.parametrize(("kw", "match"), [({"a_max": 0.0}, "a_max"), ({"lag": -0.1}, "lag"),
                                           ({"lag": math.inf}, "lag")])
def test_plant_params_are_validated(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PlantParams(**kw)


# --- disturbances ------------------------------------------------------------------------


def test_paper_disturbance_hand_values() -> None:
    # (43): d_i = [sin(i t), sin(3t) cos(t), cos(i t + pi/8)] at t = pi/2:
    # i = 1: [1, sin(3 pi/2) cos(pi/2) = 0, cos(5 pi/8) = -sin(pi/8) = -0.382683]
    # i = 2: [sin(pi) = 0, 0, cos(pi + pi/8) = -cos(pi/8) = -0.923880]
    d = PaperDisturbance(2)(math.pi / 2)
    np.testing.assert_allclose(d, [[1.0, 0.0, -0.3826834], [0.0, 0.0, -0.9238795]], atol=1e-7)
    assert PaperDisturbance(3)(np.zeros(5)).shape == (5, 3, 3)
    one = PaperDisturbance(1, indices=np.array([2.0]))
    np.testing.assert_allclose(one(1.3), PaperDisturbance(2)(1.3)[1:2])
    np.testing.assert_allclose(PaperDisturbance(2, scale=2.0)(0.7), 2 * PaperDisturbance(2)(0.7))


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 1000), amp=st.floats(0.0, 5.0))
def test_gusts_stay_within_their_bound_and_repeat(seed: int, amp: float) -> None:
    g = GustDisturbance(4, amplitude=amp, seed=seed)
    ts = np.linspace(0, 60, 3001)
    d = g(ts)
    assert d.shape == (3001, 4, 3)
    assert np.all(np.abs(d) <= g.bound * (1 + 1e-12) + 1e-15)
    np.testing.assert_array_equal(GustDisturbance(4, amplitude=amp, seed=seed)(ts), d)


def test_make_disturbance_by_name() -> None:
    assert isinstance(make_disturbance("none", 3), NoDisturbance)
    np.testing.assert_array_equal(make_disturbance("none", 3)(1.0), np.zeros((3, 3)))
    assert isinstance(make_disturbance("paper", 3), PaperDisturbance)
    with pytest.raises(ValueError, match="unknown disturbance kind"):
        make_disturbance("wind", 3)
