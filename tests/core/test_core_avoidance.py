"""Collision prediction (4)-(8) and the bounded repulsion: gcs_ptpf/core/avoidance.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gcs_ptpf.core.avoidance import (
    GRAD_CAP,
    AvoidanceParams,
    as_obstacle_arrays,
    clearance_and_gradients,
    gate_distance,
    predict_collisions,
    repulsion,
    repulsion_bound,
)

PARAMS = AvoidanceParams(K3=np.full(3, 15.0))  # paper: K3 = 15, dis_saf = 1, a_brake = 10, horizon 5


def a(*rows: list[float]) -> np.ndarray:
    return np.array(rows, dtype=float).reshape(-1, 3)


def predict(P, Q, P_ob, Q_ob, R, params: AvoidanceParams = PARAMS):
    pred, unit, vrel = predict_collisions(a(*P), a(*Q), a(*P_ob), a(*Q_ob), np.array(R, float), params)
    return pred, unit, vrel


# --- prediction (4)-(8) -----------------------------------------------------------------


def test_head_on_approach_time_is_distance_over_closing_speed() -> None:
    # vehicle at 0 moving +x at 1 m/s, bird 8 m ahead moving -x at 1 m/s: closing 2 m/s,
    # dt = 8 / 2 = 4 s, they meet (miss distance 0), Q_ib = (Q_i - Q_ob) . n = 2 * (-1) = -2
    pred, unit, vrel = predict([[0, 0, 0]], [[1, 0, 0]], [[8, 0, 0]], [[-1, 0, 0]], [0.3])
    assert pred.distance[0, 0] == pytest.approx(8.0)
    assert pred.closing[0, 0] == pytest.approx(-2.0)
    assert pred.time_to_closest[0, 0] == pytest.approx(4.0)
    assert pred.miss_distance[0, 0] == pytest.approx(0.0, abs=1e-12)
    assert pred.threat[0, 0]
    np.testing.assert_allclose(unit[0, 0], [-1, 0, 0])
    np.testing.assert_allclose(vrel[0, 0], [2, 0, 0])


def test_crossing_pair_miss_distance_by_hand() -> None:
    # bird at (10, -3) moving +y at 1 m/s; vehicle at the origin moving +x at 2 m/s:
    # rel = (-10, 3), vrel = (2, -1): dt = -(rel . vrel)/|vrel|^2 = 23 / 5 = 4.6 s,
    # miss = |(-10 + 9.2, 3 - 4.6)| = |(-0.8, -1.6)| = sqrt(3.2) = 1.78885
    pred, _, _ = predict([[0, 0, 0]], [[2, 0, 0]], [[10, -3, 0]], [[0, 1, 0]], [0.3])
    assert pred.time_to_closest[0, 0] == pytest.approx(4.6)
    assert pred.miss_distance[0, 0] == pytest.approx(math.sqrt(3.2))
    assert not pred.threat[0, 0]  # 1.789 > R + dis_saf = 1.3
    wide, _, _ = predict([[0, 0, 0]], [[2, 0, 0]], [[10, -3, 0]], [[0, 1, 0]], [1.0])
    assert wide.threat[0, 0]  # 1.789 <= 2.0


def test_receding_pair_is_clipped_to_now() -> None:
    # moving apart: the printed (5) gives dt = -4 s (a past approach); clipped to 0
    pred, _, _ = predict([[0, 0, 0]], [[-1, 0, 0]], [[8, 0, 0]], [[1, 0, 0]], [0.3])
    assert pred.time_to_closest[0, 0] == 0.0
    assert pred.miss_distance[0, 0] == pytest.approx(8.0)
    assert pred.closing[0, 0] == pytest.approx(2.0)  # positive: opening
    assert not pred.threat[0, 0]
    assert pred.brake_distance[0, 0] == 0.0
    assert pred.clearance[0, 0] == pytest.approx(8.0 - 0.3)


def test_zero_relative_velocity_gives_dt_zero_without_nan() -> None:
    pred, _, _ = predict([[0, 0, 0], [5, 5, 5]], [[1, 2, 3], [0, 0, 0]], [[3, 0, 0]], [[1, 2, 3]], [0.3])
    for field in ("distance", "closing", "time_to_closest", "miss_distance", "brake_distance",
                  "clearance"):
        assert np.all(np.isfinite(getattr(pred, field))), field
    assert pred.time_to_closest[0, 0] == 0.0
    assert pred.miss_distance[0, 0] == pytest.approx(3.0)
    assert pred.closing[0, 0] == 0.0


def test_prediction_is_clipped_to_the_horizon() -> None:
    # head-on, 30 m apart, closing 2 m/s: dt = 15 s > horizon 5 s; miss at 5 s = 30 - 10 = 20 m
    pred, _, _ = predict([[0, 0, 0]], [[1, 0, 0]], [[30, 0, 0]], [[-1, 0, 0]], [0.3])
    assert pred.time_to_closest[0, 0] == 5.0
    assert pred.miss_distance[0, 0] == pytest.approx(20.0)
    assert not pred.threat[0, 0]
    short = AvoidanceParams(K3=np.full(3, 15.0), horizon=0.0)
    pred0, _, _ = predict([[0, 0, 0]], [[1, 0, 0]], [[8, 0, 0]], [[-1, 0, 0]], [0.3], short)
    assert pred0.time_to_closest[0, 0] == 0.0 and pred0.miss_distance[0, 0] == pytest.approx(8.0)


def test_braking_distance_reduces_the_clearance() -> None:
    # closing at 5 m/s with a_brake = 10: dis_brake = 5^2 / (2 * 10) = 1.25 m; at 3 m from a bird
    # of radius 0.5 the clearance is 3 - 0.5 - 1.25 = 1.25 m (as printed it would read 4.25)
    pred, _, _ = predict([[0, 0, 0]], [[5, 0, 0]], [[3, 0, 0]], [[0, 0, 0]], [0.5])
    assert pred.brake_distance[0, 0] == pytest.approx(1.25)
    assert pred.clearance[0, 0] == pytest.approx(1.25)
    assert pred.clearance[0, 0] < pred.distance[0, 0] - 0.5


def test_prediction_shapes_for_many_pairs() -> None:
    rng = np.random.default_rng(0)
    pred, unit, vrel = predict_collisions(rng.normal(size=(5, 3)), rng.normal(size=(5, 3)),
                                          rng.normal(size=(3, 3)) + 5, rng.normal(size=(3, 3)),
                                          np.array([0.3, 0.2, 0.5]), PARAMS)
    assert pred.distance.shape == (5, 3) and unit.shape == (5, 3, 3) and vrel.shape == (5, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(unit, axis=2), 1.0)


# --- clearance gradients vs finite differences ----------------------------------------------

vec = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-5, 5))


def _clearance(P, Q, P_ob, Q_ob, R) -> np.ndarray:
    return clearance_and_gradients(P, Q, P_ob, Q_ob, R, PARAMS)[0]


@settings(max_examples=200, deadline=None)
@given(P=st.lists(vec, min_size=1, max_size=3), Q=st.lists(vec, min_size=3, max_size=3),
       P_ob=st.lists(vec, min_size=1, max_size=2), Q_ob=st.lists(vec, min_size=2, max_size=2),
       R=st.floats(0.1, 1.0))
def test_clearance_gradients_match_central_differences(P, Q, P_ob, Q_ob, R) -> None:
    P = np.array(P)
    n = P.shape[0]
    Q = np.array(Q)[:n]
    P_ob = np.array(P_ob)
    m = P_ob.shape[0]
    Q_ob = np.array(Q_ob)[:m]
    rad = np.full(m, R)
    rel = P[:, None] - P_ob[None]
    d = np.linalg.norm(rel, axis=2)
    assume(d.min() > 0.3)
    # max(0, -Q_ib) has a kink at zero closing speed, where no derivative exists
    closing = np.einsum("nmk,nmk->nm", Q[:, None] - Q_ob[None], rel) / d
    assume(np.abs(closing).min() > 1e-3)
    _, gP, gQ = clearance_and_gradients(P, Q, P_ob, Q_ob, rad, PARAMS)
    h = 1e-6
    for i in range(n):
        for k in range(3):
            for grad, which in ((gP, "P"), (gQ, "Q")):
                plus, minus = P.copy(), P.copy()
                qp, qm = Q.copy(), Q.copy()
                if which == "P":
                    plus[i, k] += h
                    minus[i, k] -= h
                else:
                    qp[i, k] += h
                    qm[i, k] -= h
                fd = (_clearance(plus, qp, P_ob, Q_ob, rad)
                      - _clearance(minus, qm, P_ob, Q_ob, rad)) / (2 * h)
                np.testing.assert_allclose(grad[i, :, k], fd[i], rtol=1e-5, atol=2e-6,
                                           err_msg=f"d x / d {which}[{i},{k}]")
                # other vehicles' clearances do not depend on vehicle i
                others = np.arange(n) != i
                np.testing.assert_allclose(fd[others], 0.0, atol=1e-8)


def test_clearance_gradient_hand_case() -> None:
    # head-on at 2 m/s, bird at (1.3, 0, 0): n = (-1, 0, 0), Q_ib = -2, c = 2/10 = 0.2,
    # Q_perp = 0: grad_P x = n, grad_Q x = c n
    x, gP, gQ = clearance_and_gradients(a([0, 0, 0]), a([2, 0, 0]), a([1.3, 0, 0]), a([0, 0, 0]),
                                        np.array([0.3]), PARAMS)
    assert x[0, 0] == pytest.approx(1.3 - 0.3 - 0.2)
    np.testing.assert_allclose(gP[0, 0], [-1, 0, 0], atol=1e-15)
    np.testing.assert_allclose(gQ[0, 0], [-0.2, 0, 0], atol=1e-15)


# --- repulsion ---------------------------------------------------------------------------


def test_repulsion_head_on_hand_value_points_away() -> None:
    # clearance x = 1.3 - 0.3 - 0.2 = 0.8, magnitude 1/0.8 - 1/1 = 0.25, |grad_P + grad_Q| = 1.2:
    # u = 15 * 0.25 * 1.2 * n = 4.5 * (-1, 0, 0); threat: dt = 0.65 s, miss 0
    u, active = repulsion(a([0, 0, 0]), a([2, 0, 0]), a([1.3, 0, 0]), a([0, 0, 0]), np.array([0.3]),
                          PARAMS)
    assert active[0, 0]
    np.testing.assert_allclose(u[0], [-4.5, 0, 0], atol=1e-12)


def test_repulsion_zero_when_clearance_exceeds_dis_saf() -> None:
    # head-on threat but clearance 5 - 0.3 - 0.05 = 4.65 > 1
    u, active = repulsion(a([0, 0, 0]), a([1, 0, 0]), a([5, 0, 0]), a([0, 0, 0]), np.array([0.3]), PARAMS)
    np.testing.assert_array_equal(u, 0.0)
    assert not active.any()
    # close but no predicted threat: the bird crosses 3 m away (miss 3 > R + dis_saf)
    u2, active2 = repulsion(a([0, 0, 0]), a([0, 0, 0]), a([1.2, 3.0, 0]), a([-5, 0, 0]),
                            np.array([0.3]), PARAMS)
    pred, _, _ = predict([[0, 0, 0]], [[0, 0, 0]], [[1.2, 3.0, 0]], [[-5, 0, 0]], [0.3])
    assert not pred.threat[0, 0]
    np.testing.assert_array_equal(u2, 0.0)
    assert not active2.any()


def test_repulsion_is_continuous_at_the_edge_of_the_zone() -> None:
    # static pair (dt = 0, miss = d): clearance x = d - R. |u| = K3 (1/x - 1/dis_saf) -> 0
    R = np.array([0.3])
    mags = []
    for eps in (1e-1, 1e-2, 1e-3, 1e-4, 1e-6):
        u, active = repulsion(a([0, 0, 0]), a([0, 0, 0]), a([1.3 - eps, 0, 0]), a([0, 0, 0]), R, PARAMS)
        assert active[0, 0]
        mags.append(float(np.linalg.norm(u)))
        x = 1.0 - eps
        assert mags[-1] == pytest.approx(15.0 * (1 / x - 1.0), rel=1e-9)
    assert mags == sorted(mags, reverse=True) and mags[-1] < 2e-5
    u, active = repulsion(a([0, 0, 0]), a([0, 0, 0]), a([1.3 + 1e-6, 0, 0]), a([0, 0, 0]), R, PARAMS)
    np.testing.assert_array_equal(u, 0.0)


def test_repulsion_saturates_at_min_clearance() -> None:
    # inside the minimum clearance (even overlapping) the push is K3 (1/0.1 - 1) = 135 per axis-unit
    R = np.array([0.3])
    for d in (0.35, 0.4, 0.3, 0.1):
        u, _ = repulsion(a([0, 0, 0]), a([0, 0, 0]), a([d, 0, 0]), a([0, 0, 0]), R, PARAMS)
        np.testing.assert_allclose(u[0], [-135.0, 0, 0], rtol=1e-12)


@settings(max_examples=300, deadline=None)
@given(d=st.floats(0.31, 3.0), closing=st.floats(0.0, 8.0), perp_frac=st.floats(0.0, 1.0),
       angle=st.floats(0, 2 * math.pi), R=st.floats(0.05, 1.0))
def test_repulsion_is_bounded_while_crossing_speed_is_below_distance(d, closing, perp_frac, angle, R) -> None:
    # The documented per-obstacle bound K3 (1/x_min - 1/dis_saf)(1 + 2c), c = closing / a_brake,
    # follows from |grad| <= 1 + c + c |Q_perp| / d, i.e. it holds when |Q_perp| <= d.
    perp = perp_frac * d
    Q = np.array([[closing, perp * math.cos(angle), perp * math.sin(angle)]])  # bird on +x
    u, _ = repulsion(a([0, 0, 0]), Q, a([d, 0, 0]), a([0, 0, 0]), np.array([R]), PARAMS)
    assert np.linalg.norm(u[0]) <= repulsion_bound(PARAMS, closing) * (1 + 1e-12)
    if np.any(u):
        assert u[0, 0] < 0  # the push has a component away from the bird


def test_repulsion_bound_holds_for_a_fast_crossing() -> None:
    # d = 0.5, R = 0.3, closing 2 m/s, crossing 4 m/s: brake 0.2, clearance 0 -> x_min = 0.1,
    # magnitude 1/0.1 - 1 = 9, c = 0.2, grad = 1.2 n + 0.2 * 4 / 0.5 t = 1.2 n + 1.6 t, |grad| = 2
    # |u| = 15 * 9 * 2 = 270; the bound gives 15 * 9 * (1 + 0.4) = 189
    Q = a([-2.0, 4.0, 0.0])
    u, active = repulsion(a([0.5, 0, 0]), Q, a([0, 0, 0]), a([0, 0, 0]), np.array([0.3]), PARAMS)
    assert active[0, 0]
    assert np.linalg.norm(u[0]) == pytest.approx(270.0)
    # (1 + 2c) assumes |Q_perp| <= d, false here (4 > 0.5); the always-valid bound uses GRAD_CAP
    assert np.linalg.norm(u[0]) > repulsion_bound(PARAMS, 2.0)
    assert np.linalg.norm(u[0]) <= repulsion_bound(PARAMS) == pytest.approx(15 * 9 * GRAD_CAP)


def test_repulsion_sums_over_obstacles_and_ignores_far_ones() -> None:
    R = np.array([0.3, 0.3, 0.3])
    P_ob = a([0.8, 0, 0], [-0.8, 0, 0], [50, 0, 0])
    u, active = repulsion(a([0, 0, 0]), a([0, 0, 0]), P_ob, np.zeros((3, 3)), R, PARAMS)
    np.testing.assert_allclose(u, 0.0, atol=1e-12)  # symmetric pushes cancel
    np.testing.assert_array_equal(active, [[True, True, False]])


def test_gate_distance_and_obstacle_validation() -> None:
    assert gate_distance(PARAMS, 5.0) == pytest.approx(1.0 + 1.25)
    p, v, r = as_obstacle_arrays([1, 2, 3], [0, 0, 0], 0.5)
    assert p.shape == (1, 3) and v.shape == (1, 3) and r.shape == (1,)
    with pytest.raises(ValueError, match="same count"):
        as_obstacle_arrays([[1, 2, 3], [4, 5, 6]], [0, 0, 0], [0.5, 0.5])
    with pytest.raises(ValueError, match="finite"):
        as_obstacle_arrays([np.nan, 2, 3], [0, 0, 0], 0.5)
    with pytest.raises(ValueError, match="radii"):
        as_obstacle_arrays([1, 2, 3], [0, 0, 0], 0.0)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"dis_saf": 0.0}, "dis_saf"),
        ({"horizon": -1.0}, "horizon"),
        ({"a_brake": 0.0}, "a_brake"),
        ({"min_clearance": 1.0}, "min_clearance"),
        ({"min_clearance": 0.0}, "min_clearance"),
        ({"form": "apf"}, "form"),
    ],
)
def test_avoidance_params_are_validated(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        AvoidanceParams(K3=np.full(3, 15.0), **kw)
