"""PTPF (16) and the barrier transform (17): gcs_ptpf/core/envelope.py.

Hand numbers (the paper's rho_1: rho0 = [25, 6, 5], rinf = [2, 0.5, 1], l = [0.01, 0.5, 1]):

    T = (rho0 - rinf) ** (1 + l)
      X: 23 ** 1.01  = exp(1.01 ln 23)  = exp(1.01 * 3.135494) = exp(3.166849) = 23.7326
      Y: 5.5 ** 1.5  = 5.5 * sqrt(5.5)  = 5.5 * 2.345208       = 12.8986
      Z: 4 ** 2      = 16 (exact)

    Left derivative at T: d/dt [(T - t)/T (rho0 - rinf) e^{-lt}] at t = T-
      = -(rho0 - rinf)/T * e^{-lT}
      X: -(23 / 23.7326) * e^{-0.237326} = -0.969131 * 0.788759 = -0.7644   (the study's number)
      Y: -(5.5 / 12.8986) * e^{-6.4493}  = -0.426403 * 1.5816e-3 = -6.744e-4
      Z: -(4 / 16) * e^{-16}             = -0.25 * 1.1254e-7    = -2.813e-8
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_ptpf.core.envelope import (
    XI_CLIP,
    Envelope,
    barrier,
    barrier_slope,
    envelope_violations,
    normalized_error,
    paper_settling_time,
    ptpf,
    ptpf_derivative,
)

RHO0 = np.array([25.0, 6.0, 5.0])
RINF = np.array([2.0, 0.5, 1.0])
L = np.array([0.01, 0.5, 1.0])
T_PAPER = np.array([23.7326, 12.8986, 16.0])


@pytest.fixture
def paper() -> Envelope:
    return Envelope.create(RHO0, RINF, L)


def _diag(env: Envelope, t: np.ndarray, fn: str = "rho") -> np.ndarray:
    """Evaluate axis p at time t[p] (rho(t) broadcasts a (3,) t into (3, 3))."""
    return np.diag(getattr(env, fn)(t))


# --- PTPF (16) ----------------------------------------------------------------------------


def test_paper_settling_times_match_hand_values(paper: Envelope) -> None:
    np.testing.assert_allclose(paper.settling_time, T_PAPER, atol=1e-4)
    np.testing.assert_allclose(paper_settling_time(RHO0, RINF, L), T_PAPER, atol=1e-4)
    assert paper.settling_time[2] == 16.0  # 4 ** 2, exact


def test_rho_starts_at_rho0(paper: Envelope) -> None:
    np.testing.assert_allclose(paper.rho(0.0), RHO0, rtol=0, atol=1e-12)


def test_rho_equals_rho_inf_at_and_after_settling(paper: Envelope) -> None:
    T = paper.settling_time
    np.testing.assert_array_equal(_diag(paper, T), RINF)
    for dt in (1e-9, 0.5, 10.0, 1e6):
        np.testing.assert_array_equal(_diag(paper, T + dt), RINF)


def test_rho_is_continuous_at_settling_time(paper: Envelope) -> None:
    T = paper.settling_time
    for eps in (1e-6, 1e-9):
        left = _diag(paper, T - eps)
        # |rho(T - eps) - rinf| <= |left derivative| * eps (+ second-order terms)
        assert np.all(left >= RINF)
        np.testing.assert_allclose(left, RINF, atol=2.0 * eps)


def test_rho_matches_printed_formula_inside_window(paper: Envelope) -> None:
    # The printed (16): (T - t) (rho0 - rinf)^(-l) exp(-l t) + rinf. At t = 5 s:
    t = 5.0
    printed = (T_PAPER - t) * (RHO0 - RINF) ** (-L) * np.exp(-L * t) + RINF
    np.testing.assert_allclose(paper.rho(t), printed, rtol=1e-5)
    # Z by hand: (16 - 5) / 4 * e^{-5} + 1 = 2.75 * 0.006737947 + 1 = 1.018529
    assert paper.rho(t)[2] == pytest.approx(1.0185294, abs=1e-6)


def test_derivative_matches_central_differences_away_from_T(paper: Envelope) -> None:
    h = 1e-6
    for t in (0.0 + 2 * h, 1.0, 3.3, 7.0, 12.0, 15.0, 20.0, 30.0):
        fd = (paper.rho(t + h) - paper.rho(t - h)) / (2 * h)
        # skip an axis whose T lies within the stencil
        near = np.abs(paper.settling_time - t) < 10 * h
        np.testing.assert_allclose(paper.rho_dot(t)[~near], fd[~near], rtol=1e-6, atol=1e-9)


def test_left_derivative_at_T_is_minus_gap_over_T_times_exp(paper: Envelope) -> None:
    T = paper.settling_time
    expected = -(RHO0 - RINF) / T * np.exp(-L * T)
    np.testing.assert_allclose(expected, [-0.7644, -6.744e-4, -2.813e-8], rtol=1e-3)
    np.testing.assert_allclose(_diag(paper, T - 1e-12, "rho_dot"), expected, rtol=1e-9)
    # ... while the right derivative is zero: rho is only C0 at T.
    np.testing.assert_array_equal(_diag(paper, T, "rho_dot"), 0.0)


def test_left_derivative_at_T_from_one_sided_differences(paper: Envelope) -> None:
    T = paper.settling_time
    h = 1e-7
    fd_left = (_diag(paper, T) - _diag(paper, T - h)) / h
    assert fd_left[0] == pytest.approx(-0.7644, abs=1e-4)
    fd_right = (_diag(paper, T + h) - _diag(paper, T)) / h
    np.testing.assert_array_equal(fd_right, 0.0)


def test_explicit_settling_time_is_used() -> None:
    # rho(t) = (T - t)/T (rho0 - rinf) e^{-lt} + rinf with T = 10: at t = 5, X:
    # 0.5 * 23 * e^{-0.05} + 2 = 11.5 * 0.951229 + 2 = 12.939138
    env = Envelope.create(RHO0, RINF, L, settling_time=10.0)
    np.testing.assert_array_equal(env.settling_time, [10.0, 10.0, 10.0])
    assert env.rho(5.0)[0] == pytest.approx(12.939138, abs=1e-6)
    np.testing.assert_allclose(env.rho(0.0), RHO0, atol=1e-12)
    np.testing.assert_array_equal(env.rho(10.0), RINF)
    np.testing.assert_array_equal(env.rho(12.0), RINF)


def test_rho_broadcasts_times() -> None:
    env = Envelope.create(RHO0, RINF, L)
    ts = np.linspace(0, 40, 17)
    r = env.rho(ts)
    assert r.shape == (17, 3)
    np.testing.assert_allclose(r[3], env.rho(ts[3]))
    assert ptpf(ts, RHO0, RINF, L, env.settling_time).shape == (17, 3)
    assert ptpf_derivative(ts, RHO0, RINF, L, env.settling_time).shape == (17, 3)


def test_scalar_parameters_broadcast_to_three_axes() -> None:
    env = Envelope.create(5.0, 1.0, 1.0)
    np.testing.assert_array_equal(env.rho0, [5.0, 5.0, 5.0])
    np.testing.assert_array_equal(env.settling_time, [16.0, 16.0, 16.0])


@pytest.mark.parametrize(
    ("rho0", "rinf", "l", "T", "match"),
    [
        ([25, 6, 5], [2, 6, 1], [0.01, 0.5, 1], None, "rho0 must exceed"),
        ([25, 6, 5], [2, 7, 1], [0.01, 0.5, 1], None, "rho0 must exceed"),
        ([25, 6, 5], [2, 0, 1], [0.01, 0.5, 1], None, "rho_inf must be > 0"),
        ([25, 6, 5], [2, -1, 1], [0.01, 0.5, 1], None, "rho_inf must be > 0"),
        ([25, 6, 5], [2, 0.5, 1], [0.01, 0.0, 1], None, "l must be > 0"),
        ([25, 6, 5], [2, 0.5, 1], [0.01, -0.5, 1], None, "l must be > 0"),
        ([25, np.nan, 5], [2, 0.5, 1], [0.01, 0.5, 1], None, "finite"),
        ([25, np.inf, 5], [2, 0.5, 1], [0.01, 0.5, 1], None, "finite"),
        ([25, 6, 5], [2, 0.5, 1], [0.01, 0.5, 1], [10, 0, 10], "settling_time"),
        ([25, 6, 5], [2, 0.5, 1], [0.01, 0.5, 1], [10, -1, 10], "settling_time"),
        ([25, 6, 5], [2, 0.5, 1], [0.01, 0.5, 1], [10, np.inf, 10], "settling_time"),
    ],
)
def test_invalid_envelope_parameters_raise(rho0, rinf, l, T, match) -> None:
    with pytest.raises(ValueError, match=match):
        Envelope.create(rho0, rinf, l, T)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_parameters_with_overflowing_settling_time_are_refused_or_finite() -> None:
    # 9999 ** 101 > 1.8e308: T = inf, then (T - t) / T = inf / inf = NaN.
    try:
        env = Envelope.create([1e4, 25, 5], [1, 2, 1], [100, 0.01, 1])
    except ValueError:
        return
    assert np.all(np.isfinite(env.rho(1.0)))


def test_constant_envelope_is_constant() -> None:
    env = Envelope.constant(RHO0)
    for t in (0.0, 1.0, 23.0, 100.0):
        np.testing.assert_array_equal(env.rho(t), RHO0)
        np.testing.assert_array_equal(env.rho_dot(t), 0.0)


envelope_params = st.tuples(
    st.floats(0.01, 50.0),  # rho_inf
    st.floats(1e-3, 60.0),  # gap rho0 - rho_inf
    st.floats(1e-3, 3.0),  # l
)


@settings(max_examples=150, deadline=None)
@given(params=envelope_params, times=st.lists(st.floats(0.0, 500.0), min_size=2, max_size=30))
def test_rho_is_monotone_non_increasing_and_positive(params, times) -> None:
    rinf, gap, l = params
    env = Envelope.create(rinf + gap, rinf, l)
    ts = np.sort(np.asarray(times))
    r = env.rho(ts)
    assert np.all(np.isfinite(r))
    assert np.all(r > 0)
    assert np.all(r >= rinf - 1e-12 * (rinf + gap))
    assert np.all(r <= rinf + gap + 1e-12 * (rinf + gap))
    assert np.all(np.diff(r, axis=0) <= 1e-12 * (rinf + gap))
    assert np.all(env.rho_dot(ts) <= 0)


@settings(max_examples=100, deadline=None)
@given(params=envelope_params, T=st.floats(0.05, 100.0), frac=st.floats(0.0, 0.999))
def test_rho_with_chosen_settling_time_hits_rho_inf_at_T(params, T, frac) -> None:
    rinf, gap, l = params
    env = Envelope.create(rinf + gap, rinf, l, settling_time=T)
    np.testing.assert_array_equal(env.rho(T), rinf)
    inside = env.rho(frac * T)
    assert np.all(inside >= rinf) and np.all(inside <= rinf + gap * (1 + 1e-12))


# --- barrier (17) -------------------------------------------------------------------------


def test_barrier_hand_values() -> None:
    # r(0.5) = ln(1.5 / 0.5) = ln 3; r(-0.5) = ln(0.5 / 1.5) = -ln 3; r(0) = ln 1 = 0
    # r(0.8) = ln(1.8 / 0.2) = ln 9 = 2 ln 3
    r = barrier([0.0, 0.5, -0.5, 0.8])
    np.testing.assert_allclose(r, [0.0, math.log(3), -math.log(3), math.log(9)], rtol=1e-14, atol=0)
    assert barrier(0.0) == 0.0


@settings(max_examples=200, deadline=None)
@given(xi=st.floats(-0.999999, 0.999999))
def test_barrier_is_odd_and_matches_printed_log(xi: float) -> None:
    r = float(barrier(xi))
    assert float(barrier(-xi)) == pytest.approx(-r, rel=1e-12, abs=1e-15)
    assert r == pytest.approx(math.log((1 + xi) / (1 - xi)), rel=1e-9, abs=1e-12)
    assert math.copysign(1.0, r) == math.copysign(1.0, xi) or xi == 0.0


@settings(max_examples=200, deadline=None)
@given(a=st.floats(-0.9999, 0.9999), b=st.floats(-0.9999, 0.9999))
def test_barrier_is_strictly_increasing(a: float, b: float) -> None:
    if a == b:
        return
    lo, hi = min(a, b), max(a, b)
    assert barrier(lo) < barrier(hi)


@pytest.mark.parametrize("xi", [-0.95, -0.5, -0.1, 0.0, 0.3, 0.7, 0.99])
def test_barrier_slope_matches_finite_differences(xi: float) -> None:
    h = 1e-6
    fd = (barrier(xi + h) - barrier(xi - h)) / (2 * h)
    assert barrier_slope(xi) == pytest.approx(2.0 / (1.0 - xi * xi), rel=1e-14)
    assert barrier_slope(xi) == pytest.approx(float(fd), rel=1e-6)
    assert barrier_slope(0.0) == 2.0


@pytest.mark.parametrize("xi", [1.0, -1.0, 1.0 + 1e-15, 5.0, -1e9, np.inf, -np.inf])
def test_barrier_is_finite_when_clipped_at_and_beyond_one(xi: float) -> None:
    r = float(barrier(xi))
    assert math.isfinite(r)
    # clipped at XI_CLIP: r = ln((2 - 1e-9) / 1e-9) = 21.416...
    assert abs(r) == pytest.approx(math.log((1 + XI_CLIP) / (1 - XI_CLIP)), rel=1e-6)
    assert math.copysign(1.0, r) == math.copysign(1.0, xi)
    assert math.isfinite(float(barrier_slope(xi)))


def test_envelope_violations_flags_outside_and_nan() -> None:
    xi = np.array([0.0, 0.5, -0.999999, 1.0, -1.0, 1.5, np.inf, -np.inf, np.nan])
    np.testing.assert_array_equal(
        envelope_violations(xi), [False, False, False, True, True, True, True, True, True]
    )
    assert envelope_violations(np.zeros((4, 3))).shape == (4, 3)


def test_normalized_error_divides_per_axis() -> None:
    np.testing.assert_allclose(normalized_error([[1.0, 1.0, 1.0]], RHO0), [[0.04, 1 / 6, 0.2]])
