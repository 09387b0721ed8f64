"""Controller (15), (17), (18), (19) with clamp and saturation, and the whole law:
gcs_ptpf/core/controller.py, gcs_ptpf/core/law.py."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_ptpf.core.controller import (
    ControllerParams,
    clamp_rows,
    formation_control,
    saturate_command,
    saturate_kernel,
)
from gcs_ptpf.core.law import FormationLaw, Obstacles
from gcs_ptpf.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
K1 = np.array([10.0, 15.0, 3.0])
K2 = np.array([5.0, 10.0, 10.0])
RHO1 = np.array([25.0, 6.0, 5.0])  # paper rho_1(0)
RHO2 = np.array([45.0, 40.0, 8.0])  # paper.toml rho_2(0)
PAPER = ControllerParams(K1=K1, K2=K2)


@pytest.fixture(scope="module")
def paper_mission():
    return load_mission(ROOT / "mission_configs" / "paper.toml")


@pytest.fixture(scope="module")
def flight_mission():
    return load_mission(ROOT / "mission_configs" / "paper_flight.toml")


def _slots(n: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(1)
    q1 = rng.uniform(-5, 5, (n, 3))
    q2 = rng.uniform(-1, 1, (n, 3))
    delta = np.arange(1, n + 1)[:, None] * np.array([4.0, 0.0, 0.0])
    gamma = np.tile([0.0, 1.0, 0.0], (n, 1))
    return q1, q2, delta, gamma


# --- (15)-(19) --------------------------------------------------------------------------


def test_zero_error_gives_zero_command() -> None:
    q1, q2, delta, gamma = _slots()
    terms = formation_control(q1 + delta, gamma.copy(), q1, q2, delta, gamma, RHO1, RHO2, PAPER)
    np.testing.assert_array_equal(terms.e1, 0.0)
    np.testing.assert_array_equal(terms.v, 0.0)  # v = -K1 r1(0) = 0
    np.testing.assert_array_equal(terms.e2, 0.0)
    np.testing.assert_array_equal(terms.u_track, 0.0)


def test_law_gives_zero_command_on_the_slots_without_obstacles(paper_mission) -> None:
    cfg = paper_mission.law
    law = FormationLaw(cfg)
    law.start(0.0)
    P = cfg.reference.position(0.0) + cfg.delta  # q1(0) = P_d(0): e1 = 0
    out = law.step(0.0, P, cfg.gamma.copy())
    np.testing.assert_array_equal(out.u, 0.0)
    np.testing.assert_array_equal(out.u_avoid, 0.0)
    assert not out.saturated.any() and not out.nonfinite.any()
    np.testing.assert_array_equal(out.rho1, RHO1)


def test_positive_position_error_commands_negative_velocity_hand_values() -> None:
    # e1 = [1, 1, 1], rho1 = [25, 6, 5]: xi1 = [0.04, 1/6, 0.2]
    # v = -K1 ln((1+xi)/(1-xi)) = -[10 ln(1.04/0.96), 15 ln 1.4, 3 ln 1.5]
    #   = -[0.800427, 5.047084, 1.216395]
    # Q = gamma: e2 = -v, xi2 = -v / [45, 40, 8] = [0.0177873, 0.1261771, 0.1520494]
    # u = -K2 ln((1+xi2)/(1-xi2)) = -[0.177891, 2.537063, 3.064754]
    q1, q2, delta, gamma = _slots(1)
    terms = formation_control(q1 + delta + 1.0, gamma.copy(), q1, q2, delta, gamma, RHO1, RHO2, PAPER)
    np.testing.assert_allclose(terms.xi1[0], [0.04, 1 / 6, 0.2], rtol=1e-14)
    np.testing.assert_allclose(terms.v[0], [-0.800427, -5.047084, -1.216395], atol=1e-6)
    np.testing.assert_allclose(terms.u_track[0], [-0.177891, -2.537063, -3.064754], atol=1e-6)
    assert np.all(terms.v < 0) and np.all(terms.u_track < 0)


@settings(max_examples=150, deadline=None)
@given(e=st.tuples(*[st.floats(-0.99, 0.99)] * 3))
def test_virtual_control_opposes_the_position_error(e) -> None:
    e1 = np.array(e) * RHO1
    q1, q2, delta, gamma = _slots(1)
    terms = formation_control(q1 + delta + e1, gamma.copy(), q1, q2, delta, gamma, RHO1, RHO2, PAPER)
    # the per-axis sign of v is minus the sign of e1 (zero where e1 is zero)
    assert np.all(terms.v[0] * e1 <= 0)
    np.testing.assert_allclose(terms.v[0], -K1 * np.log((1 + e1 / RHO1) / (1 - e1 / RHO1)),
                               rtol=1e-9, atol=1e-12)


def test_errors_outside_the_envelope_are_clipped_not_nan() -> None:
    q1, q2, delta, gamma = _slots(1)
    terms = formation_control(q1 + delta + 2 * RHO1, gamma.copy(), q1, q2, delta, gamma, RHO1, RHO2,
                              PAPER)
    assert np.all(np.isfinite(terms.v)) and np.all(np.isfinite(terms.u_track))
    np.testing.assert_allclose(terms.xi1[0], [2.0, 2.0, 2.0])  # reported unclipped
    # v = -K1 * ln((2 - 1e-9) / 1e-9) = -K1 * 21.4164
    np.testing.assert_allclose(terms.v[0], -K1 * 21.416413, rtol=1e-6)


def test_feedforward_adds_the_filter_velocity() -> None:
    q1, q2, delta, gamma = _slots()
    ff = replace(PAPER, feedforward=True)
    terms = formation_control(q1 + delta, gamma + q2, q1, q2, delta, gamma, RHO1, RHO2, ff)
    np.testing.assert_array_equal(terms.v, q2)
    np.testing.assert_allclose(terms.u_track, 0.0, atol=0)


def test_velocity_clamp_is_respected_and_keeps_direction() -> None:
    q1, q2, delta, gamma = _slots()
    clamped = replace(PAPER, v_max=2.5)
    e1 = np.random.default_rng(5).uniform(-0.9, 0.9, (6, 3)) * RHO1
    free = formation_control(q1 + delta + e1, gamma.copy(), q1, q2, delta, gamma, RHO1, RHO2, PAPER)
    terms = formation_control(q1 + delta + e1, gamma.copy(), q1, q2, delta, gamma, RHO1, RHO2, clamped)
    norms = np.linalg.norm(terms.v, axis=1)
    assert np.all(norms <= 2.5 * (1 + 1e-12))
    big = np.linalg.norm(free.v, axis=1) > 2.5
    assert big.any()
    np.testing.assert_allclose(norms[big], 2.5, rtol=1e-12)
    unit = free.v / np.linalg.norm(free.v, axis=1, keepdims=True)
    np.testing.assert_allclose(terms.v / norms[:, None], unit, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(terms.v[~big], free.v[~big])


def test_clamp_rows_with_infinite_limit_passes_through() -> None:
    u = np.array([[1e6, -2e6, 3.0]])
    np.testing.assert_array_equal(clamp_rows(u, np.inf), u)


# --- saturation -------------------------------------------------------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(rows=st.lists(st.tuples(finite, finite, finite), min_size=1, max_size=8),
       a_max=st.floats(0.1, 100.0))
def test_saturation_bounds_the_norm_and_preserves_direction(rows, a_max: float) -> None:
    u = np.array(rows)
    out = saturate_command(u, a_max)
    n_in = np.linalg.norm(u, axis=1)
    n_out = np.linalg.norm(out, axis=1)
    assert np.all(n_out <= a_max * (1 + 1e-12))
    small = n_in <= a_max
    np.testing.assert_array_equal(out[small], u[small])
    # direction kept: out = s u with 0 < s <= 1
    big = ~small
    if big.any():
        s = n_out[big] / n_in[big]
        np.testing.assert_allclose(out[big], s[:, None] * u[big], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(n_out[big], a_max, rtol=1e-12)
        assert np.all((s > 0) & (s <= 1))


def test_saturation_zeroes_and_flags_non_finite_rows() -> None:
    u = np.array([[np.nan, 1.0, 1.0], [3.0, 4.0, 0.0], [np.inf, 0.0, 0.0], [30.0, 40.0, 0.0]])
    out, raw, sat, nonf = saturate_kernel(u, 10.0)
    # entry-wise, as documented: the bad entries become zero, the row is flagged
    np.testing.assert_array_equal(out, [[0, 1, 1], [3, 4, 0], [0, 0, 0], [6, 8, 0]])
    np.testing.assert_array_equal(nonf, [True, False, True, False])
    np.testing.assert_array_equal(sat, [False, False, False, True])
    np.testing.assert_allclose(raw, [np.sqrt(2), 5.0, 0.0, 50.0])


def test_nan_position_yields_finite_command_flagged_nonfinite(flight_mission) -> None:
    cfg = flight_mission.law
    law = FormationLaw(cfg)
    law.start(0.0)
    P = cfg.reference.position(0.0) + cfg.delta + 0.5
    P[2, 1] = np.nan
    out = law.step(0.0, P, cfg.gamma.copy())
    assert np.all(np.isfinite(out.u))
    np.testing.assert_array_equal(out.nonfinite, [False, False, True, False, False, False])
    np.testing.assert_array_equal(out.u[2], 0.0)
    assert np.all(np.linalg.norm(out.u[[0, 1, 3, 4, 5]], axis=1) > 0)
    # the filters are not poisoned by a bad measurement
    out2 = law.step(0.02, cfg.reference.position(0.02) + cfg.delta, cfg.gamma.copy())
    assert np.all(np.isfinite(out2.q1)) and not out2.nonfinite.any()


def test_nan_position_without_clamp_zeroes_only_the_bad_axis(paper_mission) -> None:
    cfg = paper_mission.law  # v_max = a_max = inf: the axes stay decoupled
    law = FormationLaw(cfg)
    law.start(0.0)
    P = cfg.reference.position(0.0) + cfg.delta + 0.5
    P[2, 1] = np.nan
    out = law.step(0.0, P, cfg.gamma.copy())
    assert np.all(np.isfinite(out.u))
    np.testing.assert_array_equal(out.nonfinite, [False, False, True, False, False, False])
    assert out.u[2, 1] == 0.0
    np.testing.assert_allclose(out.u[2, [0, 2]], out.u[0, [0, 2]], rtol=1e-12)  # same error on X, Z


@settings(max_examples=60, deadline=None)
@given(scale=st.floats(0.0, 200.0), seed=st.integers(0, 10_000))
def test_law_command_never_exceeds_a_max(flight_mission, scale: float, seed: int) -> None:
    cfg = flight_mission.law  # a_max = 5.5, v_max = 2.5, birds
    a_max = cfg.controller.a_max
    law = FormationLaw(cfg)
    law.start(0.0)
    rng = np.random.default_rng(seed)
    t = float(rng.uniform(0, 40))
    P = cfg.reference.position(t) + cfg.delta + scale * rng.normal(size=(6, 3))
    Q = cfg.gamma + scale * rng.normal(size=(6, 3))
    out = law.step(t, P, Q, flight_mission.obstacles.at(t))
    norms = np.linalg.norm(out.u, axis=1)
    assert np.all(norms <= a_max * (1 + 1e-12))
    raw = out.terms.u_track + out.u_avoid
    np.testing.assert_allclose(out.raw_norm, np.linalg.norm(raw, axis=1), rtol=1e-12)
    np.testing.assert_array_equal(out.saturated, out.raw_norm > a_max)
    ok = out.raw_norm > 0
    np.testing.assert_allclose(out.u[ok] * out.raw_norm[ok, None],
                               raw[ok] * np.minimum(out.raw_norm[ok], a_max)[:, None], rtol=1e-9,
                               atol=1e-9)
    assert np.all(np.linalg.norm(out.terms.v, axis=1) <= 2.5 * (1 + 1e-12))


def test_law_adds_avoidance_to_the_tracking_term(paper_mission) -> None:
    cfg = paper_mission.law  # no saturation
    law = FormationLaw(cfg)
    law.start(0.0)
    P = cfg.reference.position(0.0) + cfg.delta
    # a bird 0.8 m in front (+x) of vehicle 1, at rest; vehicle 1 hovers (Q = gamma)
    obs = Obstacles(P[:1] + np.array([[0.8, 0.0, 0.0]]), np.zeros((1, 3)), np.array([0.3]))
    out = law.step(0.0, P, cfg.gamma.copy(), obs)
    np.testing.assert_array_equal(out.avoid_active[:, 0], [True, False, False, False, False, False])
    assert out.u_avoid[0, 0] < 0  # pushed away from the bird
    np.testing.assert_allclose(out.u, out.terms.u_track + out.u_avoid, rtol=0, atol=0)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"K1": np.array([1.0, -1.0, 1.0])}, "controller.K1"),
        ({"K2": np.array([1.0, 1.0])}, "controller.K2"),
        ({"K2": np.array([1.0, np.inf, 1.0])}, "controller.K2"),
        ({"v_max": 0.0}, "v_max"),
        ({"a_max": -1.0}, "a_max"),
    ],
)
def test_controller_params_are_validated(kw: dict, match: str) -> None:
    args = {"K1": K1, "K2": K2} | kw
    with pytest.raises(ValueError, match=match):
        ControllerParams(**args)
