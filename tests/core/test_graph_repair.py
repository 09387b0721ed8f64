"""Graph repair when vehicles are lost (gcs_ptpf/core/repair.py) and the law's graph switch
(FormationLaw.replace_graph / AgentLaw.replace_graph): docs/graph-repair.md.

Convention: a_ij > 0 iff i hears j (edge j -> i); GraphRepair edges are (from, to), 0-based.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_ptpf.core.controller import ControllerParams
from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.filters import FilterParams
from gcs_ptpf.core.law import AgentLaw, FormationLaw, LawConfig
from gcs_ptpf.core.reference import LineReference, PathReference
from gcs_ptpf.core.repair import GraphRepair, graph_record, repair_graph
from gcs_ptpf.core.topology import Graph, TopologyError
from gcs_ptpf.core.topology import repair_graph as repair_from_topology

# --- the rule -------------------------------------------------------------------------------


def weighted_chain() -> Graph:
    """1 <- P_d (b = 1), i + 1 <- i with a = 1 except a_43 = 2.5 (vehicle 4 hears 3 at 2.5)."""
    return Graph.from_edges(6, [[2, 1], [3, 2], [4, 3, 2.5], [5, 4], [6, 5]], pinned=[1])


def test_losing_the_middle_of_a_chain_reconnects_its_follower_to_its_in_neighbour() -> None:
    rep = repair_graph(weighted_chain(), [2])  # vehicle 3 lost
    assert rep.lost == (2,)
    assert rep.removed == ((1, 2), (2, 3))  # 2 -> 3 and 3 -> 4 dropped
    assert rep.added == ((1, 3),)  # 4 now hears 2 ...
    assert rep.graph.in_weights(3) == {1: 2.5}  # ... with the lost edge's weight a_43
    assert rep.pinned == () and rep.orphaned == (3, 4, 5)
    g = rep.graph
    assert g.lost == (2,) and g.in_weights(2) == {} and g.pinning[2] == 0.0
    assert g.active.tolist() == [True, True, False, True, True, True]
    g.validate()  # Assumption 1 for the five survivors
    # the other edges are untouched
    assert g.in_weights(1) == {0: 1.0} and g.in_weights(4) == {3: 1.0}
    assert rep.event() == {"lost": [3], "orphaned": [4, 5, 6],
                           "edges_added": [{"from": 2, "to": 4, "weight": 2.5}],
                           "edges_removed": [{"from": 2, "to": 3}, {"from": 3, "to": 4}],
                           "pinned": []}
    assert graph_record(15.0, g) == {"t": 15.0, "edges": [[2, 1, 1.0], [4, 2, 2.5], [5, 4, 1.0],
                                                          [6, 5, 1.0]], "pinned": [1], "lost": [3]}


def test_losing_the_pinned_vehicle_pins_its_lowest_surviving_follower_with_its_gain() -> None:
    # 1 pinned with b = 2; 2 and 3 hear 1; 3 also hears 2: pinning 2 is enough
    a = np.zeros((3, 3))
    a[1, 0] = a[2, 0] = a[2, 1] = 1.0
    g = Graph.from_adjacency(a, [2.0, 0.0, 0.0])
    rep = repair_graph(g, [0])
    assert rep.pinned == (1,) and rep.added == ()
    assert rep.event()["pinned"] == [{"vehicle": 2, "gain": 2.0}]
    np.testing.assert_array_equal(rep.graph.pinning, [0.0, 2.0, 0.0])
    assert rep.graph.in_weights(2) == {1: 1.0}
    rep.graph.validate()
    # a chain losing its head: vehicle 2 pinned
    assert repair_graph(Graph.chain(6), [0]).pinned == (1,)


def test_two_adjacent_losses_walk_back_to_the_first_survivor() -> None:
    rep = repair_graph(weighted_chain(), [1, 2])  # 2 and 3 lost: 4 hears 1
    assert rep.added == ((0, 3),) and rep.graph.in_weights(3) == {0: 2.5}
    rep = repair_graph(Graph.chain(6), [0, 1])  # 1 and 2 lost: 3 pinned
    assert rep.pinned == (2,) and rep.added == ()


def test_a_follower_that_still_has_a_path_is_left_alone() -> None:
    # 3 hears 1 and 2; losing 2 leaves it reachable through 1: nothing added
    g = Graph.from_edges(3, [[2, 1], [3, 2], [3, 1]], pinned=[1])
    rep = repair_graph(g, [1])
    assert rep.added == () and rep.pinned == () and rep.orphaned == ()
    assert rep.removed == ((0, 1), (1, 2))


def test_no_loss_changes_nothing() -> None:
    rep = repair_graph(weighted_chain(), [])
    assert not rep.changed and rep.lost == ()
    np.testing.assert_array_equal(rep.graph.adjacency, weighted_chain().adjacency)


def test_impossible_repairs_raise_a_clear_topology_error() -> None:
    # an input graph that already broke Assumption 1 (4 hears nobody): 4 cannot be reconnected
    i64 = np.int64
    broken = Graph(np.array([1, 2], i64), np.array([0, 1], i64), np.ones(2), np.array([1.0, 0, 0, 0]))
    with pytest.raises(TopologyError, match=r"vehicles 4 cannot be reconnected .* losing 2"):
        repair_graph(broken, [1])
    with pytest.raises(TopologyError, match="all 6 vehicles are lost"):
        repair_graph(Graph.chain(6), range(6))
    with pytest.raises(TopologyError, match=r"lost vehicle 7 is not a vehicle number in 1\.\.6"):
        repair_graph(Graph.chain(6), [6])
    # a lost vehicle cannot keep an edge
    with pytest.raises(TopologyError, match="lost vehicle cannot keep edges"):
        Graph(np.array([1], i64), np.array([0], i64), np.ones(1), np.array([1.0, 0.0]), (1,))


def test_repair_is_deterministic_and_depends_on_the_lost_set_only() -> None:
    g = Graph.from_edges(7, [[2, 1], [3, 1], [4, 2], [4, 3], [5, 4], [6, 4], [7, 6, 0.5], [7, 5]],
                         pinned=[1])
    a = repair_graph(g, [3, 0])
    b = repair_graph(g, [0, 3, 3])
    c = repair_from_topology(g, (3, 0))  # the lazy re-export is the same function
    for r in (b, c):
        assert (r.added, r.removed, r.pinned, r.lost) == (a.added, a.removed, a.pinned, a.lost)
        np.testing.assert_array_equal(r.graph.adjacency, a.graph.adjacency)
        np.testing.assert_array_equal(r.graph.pinning, a.graph.pinning)
    # and a repaired graph repaired again with the same set is a fixed point
    again = repair_graph(a.graph, a.lost)
    assert not again.changed
    np.testing.assert_array_equal(again.graph.adjacency, a.graph.adjacency)


@st.composite
def graph_and_loss(draw: st.DrawFn) -> tuple[Graph, list[int]]:
    n = draw(st.integers(2, 9))
    a = np.zeros((n, n))
    for i in range(1, n):  # a spanning tree from vehicle 1, then extra edges
        a[i, draw(st.integers(0, i - 1))] = draw(st.sampled_from([0.5, 1.0, 2.0]))
    for _ in range(draw(st.integers(0, n))):
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if i != j:
            a[i, j] = 1.0
    b = np.zeros(n)
    b[0] = 1.0
    for v in draw(st.lists(st.integers(0, n - 1), max_size=2)):
        b[v] = 1.5
    lost = draw(st.lists(st.integers(0, n - 1), max_size=n - 1, unique=True))
    return Graph.from_adjacency(a, b), lost


@settings(max_examples=150)
@given(graph_and_loss())
def test_any_valid_graph_losing_any_vehicles_but_one_is_repaired(case: tuple[Graph, list[int]]) -> None:
    g, lost = case
    rep = repair_graph(g, lost)
    h = rep.graph
    h.validate()  # every survivor has a path from a pinned survivor
    gone = set(lost)
    assert set(h.lost) == gone
    orig = g.adjacency
    new = h.adjacency
    for i in range(g.count):
        for j in range(g.count):
            if i in gone or j in gone:
                assert new[i, j] == 0.0
            elif orig[i, j] > 0:
                assert new[i, j] == orig[i, j]  # survivors' own edges kept, weights too
            elif new[i, j] > 0:
                assert (j, i) in rep.added and i in rep.orphaned  # only orphans gain edges
    assert set(rep.pinned) <= set(rep.orphaned)


# --- the law across a graph switch: no jump, orphans converge again --------------------------

C0, C1, C2 = 2.0, 6.0, 12.0


def chain_law(ref: LineReference | PathReference, initial: str = "zero") -> LawConfig:
    n = 6
    env = Envelope.constant(np.full(3, 50.0))
    return LawConfig(
        graph=Graph.chain(n), reference=ref, filter=FilterParams(c0=C0, c1=C1, c2=C2),
        position_envelope=env, velocity_envelope=env,
        controller=ControllerParams(K1=np.ones(3), K2=np.ones(3)),
        delta=np.zeros((n, 3)), gamma=np.zeros((n, 3)), filter_initial=initial,
    )


PATH = PathReference(np.array([[0.0, 0, 3], [30.0, 0, 3], [30.0, 25, 6], [0.0, 25, 4]]),
                     speed=2.0, accel=1.0, turn_radius=4.0, start_speed=0.5)
H = 0.02  # one tick = one filter sub-step (max_substep 0.02)


def one_tick_bound(g: Graph, F: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Hand-derived bound on |q1(t + h) - q1(t)| and |q2(t + h) - q2(t)| for one sub-step h of
    the linearly-implicit step of (12)-(13) with graph ``g`` (docs/graph-repair.md):

        dq2 = h (f0 - h c2 DG q2) / (1 + h c0 + (h^2 c2 + h c1) DG),  DG >= 0
        |f0| <= |s| + c0 |q2| + c0 (F1 + F2),   s = c2 z1 + c1 z2,
        h^2 c2 DG / (1 + h c0 + (h^2 c2 + h c1) DG) <= h c2 / c1 = h c0
        => |dq2| <= h (|s| + 2 c0 |q2| + c0 (F1 + F2)),   |dq1| = h |q2 + dq2|

    with z1 = sum_j a_ij (q1_i - q1_j - h q2_j) + b_i (q1_i - P_d(t + h)) and
    z2 = sum_j a_ij (q2_i - q2_j) + b_i (q2_i - dP_d(t + h)), all from the states at t."""
    A, b = g.adjacency, g.pinning.copy()
    b[list(g.lost)] = 1.0  # a lost row runs as a lone pinned agent (LawArrays.set_graph)
    q1, q2, F1, F2 = F
    Pd, Vd = PATH.position(t + H), PATH.velocity(t + H)
    z1 = (A.sum(1)[:, None] * q1 - A @ (q1 + H * q2)) + b[:, None] * (q1 - Pd)
    z2 = (A.sum(1)[:, None] * q2 - A @ q2) + b[:, None] * (q2 - Vd)
    s = C2 * z1 + C1 * z2
    dq2 = H * (np.abs(s) + 2 * C0 * np.abs(q2) + C0 * np.abs(F1 + F2))
    return H * (np.abs(q2) + dq2), dq2


def run_until(law: FormationLaw, t0: float, t1: float, tick: float = H) -> float:
    t = t0
    while t < t1 - 1e-9:
        t += tick
        law.advance(t)
    return t


def test_filters_do_not_jump_when_the_graph_is_repaired_and_the_orphans_converge_again() -> None:
    cfg = chain_law(PATH)
    law = FormationLaw(cfg)
    law.start(0.0)
    t = run_until(law, 0.0, 1.5)  # mid-transient: the filters still disagree
    before = law.state.data.copy()  # type: ignore[union-attr]
    assert np.abs(before[0, 3] - before[0, 1]).max() > 0.3  # 4 and 2 disagree
    rep = repair_graph(cfg.graph, [2])  # vehicle 3 lost: 4 now hears 2
    law.replace_graph(rep)
    b1, b2 = one_tick_bound(rep.graph, before, t)
    t = run_until(law, t, t + H)
    after = law.state.data
    d1, d2 = np.abs(after[0] - before[0]), np.abs(after[1] - before[1])
    assert np.all(d1 <= b1 + 1e-12) and np.all(d2 <= b2 + 1e-12), (d1.max(), b1.max())
    assert d1.max() < 0.1  # a few cm in one tick, not the metres of a restart (below)
    # survivors reconverge to P_d (the path ends at ~44 s)
    t = run_until(law, t, 46.0)
    err = np.abs(law.state.q1 - PATH.position(t))  # type: ignore[union-attr]
    survivors = [0, 1, 3, 4, 5]
    assert err[survivors].max() < 0.005, err.max(1)
    assert np.all(np.isfinite(law.state.data))  # type: ignore[union-attr]


def test_negative_control_restarting_the_filters_with_the_new_graph_jumps() -> None:
    cfg = chain_law(PATH)
    law = FormationLaw(cfg)
    law.start(0.0)
    t = run_until(law, 0.0, 3.0)
    before = law.state.data.copy()  # type: ignore[union-attr]
    rep = repair_graph(cfg.graph, [2])
    b1, _ = one_tick_bound(rep.graph, before, t)
    fresh = FormationLaw(LawConfig(**{**cfg.__dict__, "graph": rep.graph}))  # restart: no state kept
    fresh.start(t)
    run_until(fresh, t, t + H)
    assert np.any(np.abs(fresh.state.data[0] - before[0]) > b1)  # type: ignore[union-attr]


def test_negative_control_orphans_without_repair_never_reach_the_leader() -> None:
    cfg = chain_law(PATH)
    law = FormationLaw(cfg)
    law.start(0.0)
    t = run_until(law, 0.0, 3.0)
    g = cfg.graph
    keep = (g.receivers != 2) & (g.senders != 2)
    pin = g.pinning.copy()
    orphaned = Graph(g.receivers[keep], g.senders[keep], g.weights[keep], pin, (2,))
    with pytest.raises(TopologyError, match="vehicles 4, 5, 6 cannot be reached"):
        law.replace_graph(orphaned)
    with np.errstate(invalid="ignore", divide="ignore"):
        law.replace_graph(orphaned, validate=False)
        t = run_until(law, t, 10.0)
    q1 = law.state.q1  # type: ignore[union-attr]
    assert not np.all(np.isfinite(q1[3:]))  # D = 0: the bound estimator's 0/0
    assert np.abs(q1[:2] - PATH.position(t)).max() < 0.5  # the connected ones still track


def test_agent_law_switches_graph_like_the_formation_law() -> None:
    cfg = chain_law(PATH)
    whole = FormationLaw(cfg)
    agents = [AgentLaw(cfg, i) for i in range(cfg.count)]
    whole.start(0.0)
    msgs = {i: a.start(0.0) for i, a in enumerate(agents)}
    rep = repair_graph(cfg.graph, [2])
    P = np.zeros((cfg.count, 3))
    worst_f = worst_u = 0.0
    for k in range(1, 120):
        t = H * k
        if k == 50:
            whole.replace_graph(rep)
            for a in agents:
                a.replace_graph(rep)
            msgs = {i: m for i, m in msgs.items() if i != 2}  # nobody hears 3 any more
            assert agents[3].in_neighbours == [1] and agents[2].lost
        out = whole.step(t, P, P)
        new = {}
        for i, a in enumerate(agents):
            o, new[i] = a.step(t, P[i], P[i], msgs)
            worst_u = max(worst_u, float(np.abs(o.u[0] - out.u[i]).max()))
            worst_f = max(worst_f, float(np.abs(new[i].data - whole.state.data[:, i]).max()))  # type: ignore[union-attr]
        msgs = new
        if k >= 50:
            assert np.all(out.u[2] == 0.0)  # the lost vehicle is commanded nothing
    assert worst_f <= 1e-12 and worst_u <= 1e-12


def test_replace_graph_refuses_another_size() -> None:
    law = FormationLaw(chain_law(PATH))
    with pytest.raises(TopologyError, match="replacement graph has 5 vehicles"):
        law.replace_graph(Graph.chain(5))
    assert isinstance(repair_graph(Graph.chain(6), [2]), GraphRepair)


def test_lemma1_holds_for_the_survivors_of_a_repaired_graph() -> None:
    lem = repair_graph(weighted_chain(), [2]).graph.lemma1()
    assert lem.theta.shape == (5,) and lem.holds_corrected
