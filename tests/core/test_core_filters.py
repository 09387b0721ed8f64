"""Distributed leader filters (12)-(13) and the stable bound estimator: gcs_ptpf/core/filters.py.

The vectorised step (``advance_all`` / ``FormationLaw``) and the per-agent step
(``advance_agent`` / ``AgentLaw``, own state + in-neighbours' messages only) must compute the
same numbers; the filters must track the leader reference with the paper's gains.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcs_ptpf.core import jit
from gcs_ptpf.core.filters import (
    FilterMessage,
    FilterParams,
    FilterState,
    advance_agent,
    advance_all,
    message_sums,
    substep_count,
)
from gcs_ptpf.core.law import AgentLaw, FormationLaw
from gcs_ptpf.core.reference import LineReference, PathReference, Reference
from gcs_ptpf.core.topology import Graph
from gcs_ptpf.mission import load_mission

ROOT = Path(__file__).resolve().parents[2]
PAPER_LINE = LineReference.create([0.0, 0.0, 3.0], [0.0, 1.0, 0.0])  # P_d = [0, t, 3]


def random_pinned_graph(n: int = 8, seed: int = 3) -> Graph:
    """A weighted digraph with vehicles 1, 4 and 7 pinned, every vehicle reachable."""
    rng = np.random.default_rng(seed)
    a = np.zeros((n, n))
    for i in range(1, n):
        a[i, rng.integers(0, i)] = rng.uniform(0.3, 2.0)  # spanning tree from vehicle 1
    extra = rng.random((n, n)) < 0.25
    a[extra] = rng.uniform(0.3, 2.0, size=extra.sum())
    np.fill_diagonal(a, 0.0)
    b = np.zeros(n)
    b[[0, 3, 6]] = 1.0
    g = Graph.from_adjacency(a, b)
    g.validate()
    return g


def vector_args(g: Graph) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray, np.ndarray]:
    b = g.pinning.reshape(-1, 1)
    return g.neighbour_table(), g.in_degree.reshape(-1, 1) + b, b


def run_filters(g: Graph, ref: Reference, params: FilterParams, dt: float, t_end: float,
                mode: str = "zero", after: float = 30.0) -> tuple[FilterState, float]:
    """Vectorised filters from ``mode``; returns the final state and max |q1 - P_d| after ``after``."""
    table, D, b = vector_args(g)
    state = FilterState.initial(g.count, ref, 0.0, mode)
    worst, k = 0.0, 0
    while k * dt < t_end - 1e-9:
        state = advance_all(state, table, D, b, ref, k * dt, dt, params)
        k += 1
        if k * dt >= after:
            worst = max(worst, float(np.abs(state.q1 - ref.position(k * dt)).max()))
    return state, worst


# --- per-agent == vectorised --------------------------------------------------------------


@pytest.mark.parametrize("switch", ["tanh", "sign"])
def test_per_agent_filters_equal_vectorised_on_random_pinned_graph(switch: str) -> None:
    g = random_pinned_graph()
    ref = PathReference(np.array([[0.0, 0, 3], [30.0, 0, 3], [30.0, 25, 6], [0.0, 25, 4]]),
                        speed=2.0, accel=1.0, turn_radius=4.0, start_speed=0.5)
    params = FilterParams(switch=switch)
    table, D, b = vector_args(g)
    weights = [g.in_weights(i) for i in range(g.count)]
    state = FilterState.initial(g.count, ref, 0.0, "zero")
    msgs = {i: state.agent(i) for i in range(g.count)}
    dt, worst = 0.02, 0.0
    for k in range(2000):
        t0 = k * dt
        state = advance_all(state, table, D, b, ref, t0, dt, params)
        msgs = {i: advance_agent(msgs[i], weights[i], float(g.pinning[i]), msgs, ref, t0, dt, params)
                for i in range(g.count)}
        for i in range(g.count):
            worst = max(worst, float(np.abs(msgs[i].data - state.data[:, i, :]).max()))
    assert np.all(np.isfinite(state.data))
    assert worst <= 1e-12
    # and the run did something: the filters moved from zero towards the path
    assert np.abs(state.q1).max() > 1.0


def test_per_agent_filters_equal_vectorised_above_the_jit_size_threshold(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # Above jit.SMALL_N vehicles the vectorised step runs as numpy while the one-agent step
    # stays compiled: the two backends must still agree. (Threshold lowered: a quick run.)
    monkeypatch.setattr(jit, "SMALL_N", 60)
    n = jit.SMALL_N + 5
    g = random_pinned_graph(n=n, seed=5)
    ref = LineReference.create([1.0, -2.0, 3.0], [0.5, 1.0, 0.1])
    params = FilterParams()
    table, D, b = vector_args(g)
    weights = [g.in_weights(i) for i in range(n)]
    state = FilterState.initial(n, ref, 0.0, "zero")
    msgs = {i: state.agent(i) for i in range(n)}
    worst = 0.0
    for k in range(150):
        state = advance_all(state, table, D, b, ref, 0.02 * k, 0.02, params)
        msgs = {i: advance_agent(msgs[i], weights[i], float(g.pinning[i]), msgs, ref, 0.02 * k, 0.02,
                                 params) for i in range(n)}
        # two backends: numba's libm and numpy's SIMD tanh/exp differ in the last bit, and the
        # stiff switch (slope 1200 1/s) amplifies that over 150 steps; same-backend runs agree
        # to 1e-12 (the tests above)
        scale = max(1.0, float(np.abs(state.data).max()))
        worst = max(worst, max(float(np.abs(msgs[i].data - state.data[:, i, :]).max())
                               for i in range(n)) / scale)
    assert worst <= 1e-9


def test_agent_law_equals_formation_law_on_the_paper_chain_with_obstacles() -> None:
    mission = load_mission(ROOT / "mission_configs" / "paper_intent.toml")
    cfg = mission.law
    n = cfg.count
    whole = FormationLaw(cfg)
    agents = [AgentLaw(cfg, i) for i in range(n)]
    whole.start(0.0)
    msgs = {i: a.start(0.0) for i, a in enumerate(agents)}
    assert agents[3].in_neighbours == [2]
    phase = np.arange(n)[:, None] * np.array([1.0, 2.0, 3.0])
    worst_u = worst_f = 0.0
    active_steps = 0
    for k in range(2000):
        t = 0.02 * k
        # a synthetic flight: the slots plus bounded wobble (stays inside rho1 = rho0 at t = 0)
        P = cfg.reference.position(t) + cfg.delta + 0.6 * np.sin(0.7 * t + phase)
        Q = cfg.gamma + 0.4 * np.cos(0.7 * t + phase)
        obs = mission.obstacles.at(t)
        out = whole.step(t, P, Q, obs)
        new = {}
        for i, agent in enumerate(agents):
            o, new[i] = agent.step(t, P[i], Q[i], msgs, obs)
            worst_u = max(worst_u, float(np.abs(o.u[0] - out.u[i]).max()))
            worst_u = max(worst_u, float(np.abs(o.terms.data[:, 0] - out.terms.data[:, i]).max()))
            worst_f = max(worst_f, float(np.abs(new[i].data - whole.state.data[:, i, :]).max()))
            assert bool(o.nonfinite[0]) == bool(out.nonfinite[i])
        msgs = new
        active_steps += int(out.avoid_active.any())
    assert worst_u <= 1e-12 and worst_f <= 1e-12
    assert active_steps > 0  # the comparison covered avoidance too


def test_message_sums_name_a_missing_neighbour() -> None:
    msg = FilterMessage(np.ones((4, 3)))
    nb, deg = message_sums({0: 2.0, 2: 0.5}, {0: msg, 2: msg})
    np.testing.assert_array_equal(nb[:, 0, :], np.full((4, 3), 2.5))
    assert deg == 2.5
    with pytest.raises(KeyError, match="no filter message from in-neighbour 3"):
        message_sums({0: 1.0, 2: 1.0}, {0: msg})


# --- tracking ----------------------------------------------------------------------------


@pytest.mark.parametrize("switch", ["tanh", "sign"])
def test_filters_track_the_paper_line_on_the_chain(switch: str) -> None:
    # From q = 0 (3 m below and 0 m behind P_d), paper gains c0, c1, c2 = 2, 6, 12.
    g = Graph.chain(6)
    state, worst = run_filters(g, PAPER_LINE, FilterParams(switch=switch), dt=0.02, t_end=40.0)
    assert worst < 0.05  # a few cm for every agent from 30 s on
    np.testing.assert_allclose(state.q2, np.tile([0.0, 1.0, 0.0], (6, 1)), atol=1e-6)
    # bound estimates converge to F1 = |dP_d| = [0, 1, 0] and F2 = 0 at every agent
    np.testing.assert_allclose(state.F1, np.tile([0.0, 1.0, 0.0], (6, 1)), atol=1e-6)
    np.testing.assert_allclose(state.F2, 0.0, atol=1e-12)


@pytest.mark.parametrize("switch", ["tanh", "sign"])
def test_filters_track_on_a_random_graph_with_several_pinned_agents(switch: str) -> None:
    g = random_pinned_graph()
    ref = LineReference.create([2.0, -1.0, 3.0], [0.5, 1.0, -0.05])
    state, worst = run_filters(g, ref, FilterParams(switch=switch), dt=0.02, t_end=40.0)
    assert worst < 0.05
    np.testing.assert_allclose(state.F1, np.tile([0.5, 1.0, 0.05], (g.count, 1)), atol=1e-6)


def test_filters_settle_near_the_end_of_a_curved_path() -> None:
    # After the path stops the sampled filters sit in a small limit cycle (q2 about +-0.016 m/s
    # from sub-step to sub-step; q1 frozen 7.5 mm to 3.3 cm off on this graph, depending on
    # rounding, i.e. on the backend): bounded, no drift, but not the exact consensus of Theorem 1.
    g = random_pinned_graph()
    ref = PathReference(np.array([[0.0, 0, 3], [15.0, 0, 3], [15.0, 12, 5]]), speed=2.0, accel=1.0,
                        turn_radius=3.0)
    # with 5 ms sub-steps; 20 ms (the default) cycles wider, q2 about +-0.07 m/s
    state, _ = run_filters(g, ref, FilterParams(max_substep=0.005), dt=0.02, t_end=ref.end_time + 25.0,
                           mode="reference")
    np.testing.assert_allclose(state.q1, np.tile(ref.waypoints[-1], (g.count, 1)), atol=0.05)
    assert np.abs(state.q2).max() < 0.05
    np.testing.assert_allclose(state.F1, np.tile(ref.bounds[0], (g.count, 1)), atol=1e-6)
    np.testing.assert_allclose(state.F2, np.tile(ref.bounds[1], (g.count, 1)), atol=1e-6)


def test_filters_started_on_the_reference_lag_only_while_bounds_are_estimated() -> None:
    # Bound estimates start at zero, so at first the sgn/tanh compensation is off and each hop
    # lags the moving leader by up to c0/c2 |dP_d| = 1/6 m (docs: 6 hops -> 1 m); once F-hat has
    # converged (the chain's consensus, ~15 s for the 6th agent) the lag is gone.
    g = Graph.chain(6)
    _, early = run_filters(g, PAPER_LINE, FilterParams(), dt=0.02, t_end=15.0, mode="reference",
                           after=0.0)
    assert early <= 6 * (2.0 / 12.0) * 1.0
    _, late = run_filters(g, PAPER_LINE, FilterParams(), dt=0.02, t_end=40.0, mode="reference",
                          after=20.0)
    assert late < 0.05


@pytest.mark.parametrize("h", [0.05, 0.1])
def test_filter_is_stable_with_a_large_substep(h: float) -> None:
    # One sub-step per control interval of h: the tanh switch's slope c0 F c1 / width is
    # 1200 1/s, so an explicit step of 0.05 s would diverge; the linearly implicit one does not.
    params = FilterParams(switch="tanh", max_substep=h)
    state, worst = run_filters(Graph.chain(6), PAPER_LINE, params, dt=h, t_end=40.0)
    assert np.all(np.isfinite(state.data))
    # first-order lag: about one sub-step of reference motion per hop, 6 hops * h * 1 m/s
    assert worst <= 6 * h * 1.0 + 0.05
    np.testing.assert_allclose(state.q2, np.tile([0.0, 1.0, 0.0], (6, 1)), atol=1e-6)


def test_a_line_is_tracked_without_lag_at_any_substep() -> None:
    # The implicit step evaluates the reference and the neighbours' extrapolation at the end of
    # each sub-step: a constant-velocity leader is followed without the per-hop lag h |v| that
    # start-of-step inputs give (6 hops x 20 ms x 1 m/s = 12 cm).
    for h in (0.02, 0.005):
        _, err = run_filters(Graph.chain(6), PAPER_LINE, FilterParams(max_substep=h), dt=0.02,
                             t_end=35.0, mode="reference", after=5.0)
        assert err < 2e-3, (h, err)


def test_curved_path_error_shrinks_with_the_substep() -> None:
    ref = PathReference(np.array([[0.0, 0, 3], [25.0, 0, 3], [25.0, 8.5, 3], [0.0, 8.5, 3]]),
                        speed=1.5, accel=0.5, turn_radius=4.25)
    errs = [run_filters(Graph.chain(6), ref, FilterParams(max_substep=h), dt=0.02,
                        t_end=ref.end_time, mode="reference", after=0.0)[1] for h in (0.02, 0.005)]
    assert errs[1] < errs[0] < 0.15, errs


# --- small pieces ----------------------------------------------------------------------


def test_substep_count() -> None:
    assert substep_count(0.02, FilterParams()) == 1  # default max_substep: 20 ms
    p = FilterParams(max_substep=0.005)
    assert substep_count(0.02, p) == 4
    assert substep_count(0.001, p) == 1
    assert substep_count(0.005, p) == 1
    assert substep_count(0.0051, p) == 2


def test_zero_interval_does_not_advance() -> None:
    g = Graph.chain(3)
    table, D, b = vector_args(g)
    st = FilterState.initial(3, PAPER_LINE, 0.0, "zero")
    assert advance_all(st, table, D, b, PAPER_LINE, 0.0, 0.0, FilterParams()) is st
    msg = st.agent(1)
    assert advance_agent(msg, {0: 1.0}, 0.0, {0: st.agent(0)}, PAPER_LINE, 0.0, 0.0, FilterParams()) is msg


def test_initial_states() -> None:
    st = FilterState.initial(4, PAPER_LINE, 2.0, "reference")
    np.testing.assert_array_equal(st.q1, np.tile([0.0, 2.0, 3.0], (4, 1)))
    np.testing.assert_array_equal(st.q2, np.tile([0.0, 1.0, 0.0], (4, 1)))
    # the bound estimates start at the plan's bounds: sup |dP_d| = [0, 1, 0], sup |ddP_d| = 0
    np.testing.assert_array_equal(st.F1, np.tile([0.0, 1.0, 0.0], (4, 1)))
    np.testing.assert_array_equal(st.F2, 0.0)
    np.testing.assert_array_equal(FilterState.initial(4, PAPER_LINE, 2.0, "zero").data, 0.0)
    with pytest.raises(ValueError, match="reference' or 'zero'"):
        FilterState.initial(4, PAPER_LINE, 0.0, "leader")


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"c0": 0.5, "c1": 6.0, "c2": 3.0}, "c0 must be >= 1"),
        ({"c0": 2.0, "c1": 3.0, "c2": 6.0}, "c1 must exceed c0 \\+ 1"),
        ({"c0": 2.0, "c1": 6.0, "c2": 13.0}, "c2 must equal c0 \\* c1"),
        ({"switch": "sat"}, "switch"),
        ({"width": 0.0}, "width"),
        ({"estimator_gain": -1.0}, "estimator_gain"),
        ({"max_substep": 0.0}, "max_substep"),
    ],
)
def test_filter_params_are_validated(kw: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        FilterParams(**kw)
