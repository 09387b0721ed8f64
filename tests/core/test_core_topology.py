"""Graph, Assumption 1 and Lemma 1: gcs_ptpf/core/topology.py.

Convention: a_ij > 0 iff vehicle i receives from j; edges are [receiver, sender(, weight)],
1-based in from_edges, 0-based in the arrays.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcs_ptpf.core.topology import Graph, TopologyError, neighbour_sum

# --- construction and errors -------------------------------------------------------------


def test_chain_builds_leader_follower_line() -> None:
    g = Graph.chain(6)
    assert g.count == 6
    expected = np.zeros((6, 6))
    for i in range(1, 6):
        expected[i, i - 1] = 1.0  # i receives from i - 1
    np.testing.assert_array_equal(g.adjacency, expected)
    np.testing.assert_array_equal(g.pinning, [1, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(g.in_degree, [0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(g.laplacian, np.diag(g.in_degree) - expected)
    g.validate()
    assert g.unreachable() == []
    assert g.in_neighbours(3).tolist() == [2]
    assert g.in_weights(0) == {}


def test_from_edges_matches_adjacency() -> None:
    g = Graph.from_edges(4, [[2, 1], [3, 1, 2.5], [3, 2], [4, 3, 0.5], [1, 4]], pinned=[1, 3])
    a = np.zeros((4, 4))
    a[1, 0], a[2, 0], a[2, 1], a[3, 2], a[0, 3] = 1.0, 2.5, 1.0, 0.5, 1.0
    np.testing.assert_array_equal(g.adjacency, a)
    np.testing.assert_array_equal(g.pinning, [1, 0, 1, 0])
    assert g.in_weights(2) == {0: 2.5, 1: 1.0}
    g2 = Graph.from_adjacency(a, [1, 0, 1, 0])
    np.testing.assert_array_equal(g2.adjacency, a)


def test_assumption1_violation_names_the_isolated_vehicle() -> None:
    # 5 vehicles, chain 1 -> 2 -> 3 -> 5, vehicle 4 hears nobody
    g = Graph.from_edges(5, [[2, 1], [3, 2], [5, 3]], pinned=[1])
    assert g.unreachable() == [4]
    with pytest.raises(TopologyError, match=r"vehicles 4 cannot be reached"):
        g.validate()


def test_assumption1_violation_names_every_unreachable_vehicle() -> None:
    # 4 is isolated and 5 hears only 4: both are lost
    g = Graph.from_edges(5, [[2, 1], [3, 2], [5, 4]], pinned=[1])
    with pytest.raises(TopologyError, match=r"vehicles 4, 5 cannot be reached"):
        g.validate()
    with pytest.raises(TopologyError):
        g.lemma1()


def test_reachability_follows_edge_direction() -> None:
    # 1 pinned, 1 receives from 2 (edge 2 -> 1): 2 is NOT reachable from 1
    g = Graph.from_edges(2, [[1, 2]], pinned=[1])
    assert g.unreachable() == [2]
    assert Graph.from_edges(2, [[2, 1]], pinned=[1]).unreachable() == []


def test_no_pinned_vehicle_is_refused() -> None:
    g = Graph.from_edges(3, [[2, 1], [3, 2], [1, 3]], pinned=[])
    with pytest.raises(TopologyError, match="no vehicle is pinned"):
        g.validate()


@pytest.mark.parametrize(
    ("edges", "pinned", "match"),
    [
        ([[2, 2]], [1], "vehicle 2 cannot receive from itself"),
        ([[2, 1], [3, 2], [2, 1]], [1], r"edge 2: 2 <- 1 is given twice"),
        ([[2, 1], [2, 1, 3.0]], [1], "given twice"),
        ([[2, 7]], [1], "sender 7 is not a vehicle number in 1..3"),
        ([[0, 1]], [1], "receiver 0 is not a vehicle number"),
        ([[4, 1]], [1], "receiver 4 is not a vehicle number"),
        ([[2, 1, 0.0]], [1], "weight must be > 0"),
        ([[2, 1, -1.0]], [1], "weight must be > 0"),
        ([[2, 1, float("nan")]], [1], "weight must be > 0"),
        ([[2, 1, float("inf")]], [1], "weight must be > 0"),
        ([[2]], [1], "edge 0 must be"),
        ([[2, 1, 1.0, 4]], [1], "edge 0 must be"),
        ([[2, 1]], [4], "pinned vehicle 4 is not a vehicle number"),
    ],
)
def test_bad_edges_raise_naming_the_edge(edges, pinned, match) -> None:
    with pytest.raises(TopologyError, match=match):
        Graph.from_edges(3, edges, pinned)


def test_direct_construction_validates_arrays() -> None:
    i64 = np.int64
    with pytest.raises(TopologyError, match="self-loops"):
        Graph(np.array([1], i64), np.array([1], i64), np.ones(1), np.array([1.0, 0.0]))
    with pytest.raises(TopologyError, match="given twice"):
        Graph(np.array([1, 1], i64), np.array([0, 0], i64), np.ones(2), np.array([1.0, 0.0]))
    with pytest.raises(TopologyError, match="endpoints"):
        Graph(np.array([2], i64), np.array([0], i64), np.ones(1), np.array([1.0, 0.0]))
    with pytest.raises(TopologyError, match="weights must be > 0"):
        Graph(np.array([1], i64), np.array([0], i64), np.zeros(1), np.array([1.0, 0.0]))
    with pytest.raises(TopologyError, match="pinning gains >= 0"):
        Graph(np.array([1], i64), np.array([0], i64), np.ones(1), np.array([-1.0, 0.0]))
    with pytest.raises(TopologyError, match="square"):
        Graph.from_adjacency(np.zeros((2, 3)), [1, 0])
    with pytest.raises(TopologyError, match=">= 0"):
        Graph.from_adjacency(np.array([[0, -1.0], [1, 0]]), [1, 0])
    assert issubclass(TopologyError, ValueError)


# --- random graphs ------------------------------------------------------------------------


@st.composite
def digraphs(draw, assumption1: bool = True, max_n: int = 8) -> Graph:
    """Random weighted digraphs; with ``assumption1`` every vehicle is reachable from a pin."""
    n = draw(st.integers(1, max_n))
    weights = st.sampled_from([1.0, 0.5, 2.0, 3.7, 0.1])
    a = np.zeros((n, n))
    if assumption1:
        order = draw(st.permutations(range(n)))
        for k in range(1, n):  # spanning tree: order[k] receives from an earlier vertex
            j = order[draw(st.integers(0, k - 1))]
            a[order[k], j] = draw(weights)
    for _ in range(draw(st.integers(0, n * n))):
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if i != j:
            a[i, j] = draw(weights)
    pins = np.array([draw(st.booleans()) for _ in range(n)], dtype=float)
    if assumption1:
        pins[order[0]] = 1.0
    return Graph.from_adjacency(a, pins)


@settings(max_examples=150, deadline=None)
@given(g=digraphs(assumption1=False), data=st.data())
def test_neighbour_table_reproduces_adjacency_product(g: Graph, data: st.DataObject) -> None:
    x = np.array(data.draw(st.lists(
        st.tuples(*[st.floats(-1e3, 1e3)] * 3), min_size=g.count, max_size=g.count)))
    idx, w = g.neighbour_table()
    expected = g.adjacency @ x
    np.testing.assert_allclose((w[:, :, None] * x[idx]).sum(1), expected, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(neighbour_sum(idx, w, x), expected, rtol=1e-12, atol=1e-9)
    for i in range(g.count):
        k = int(np.count_nonzero(w[i]))
        assert idx[i, :k].tolist() == g.in_neighbours(i).tolist()  # ascending senders
        assert np.all(w[i, k:] == 0.0)  # padding carries no weight


@settings(max_examples=150, deadline=None)
@given(g=digraphs(assumption1=True))
def test_assumption1_graphs_validate_and_give_positive_theta(g: Graph) -> None:
    g.validate()
    lem = g.lemma1()
    H = g.laplacian + np.diag(g.pinning)
    # Lemma 1, first half: L + B is non-singular and theta = (L + B)^-1 1 > 0
    assert np.linalg.matrix_rank(H) == g.count
    np.testing.assert_allclose(H @ lem.theta, np.ones(g.count), rtol=1e-9)
    assert np.all(lem.theta > 0)
    np.testing.assert_allclose(lem.P, np.diag(1.0 / lem.theta))
    np.testing.assert_allclose(lem.Q, lem.P @ H + H.T @ lem.P)


@settings(max_examples=150, deadline=None)
@given(g=digraphs(assumption1=True))
def test_lemma1_holds_for_undirected_graphs(g: Graph) -> None:
    # Symmetrise: column sums of L + B are then b_j >= 0, so Q theta = 1/theta + b > 0 with Q a
    # symmetric Z-matrix: Q is an M-matrix, positive definite.
    a = np.maximum(g.adjacency, g.adjacency.T)
    lem = Graph.from_adjacency(a, g.pinning).lemma1()
    assert lem.holds
    assert lem.lambda_min_Q > 0


@settings(max_examples=150, deadline=None)
@given(g=digraphs(assumption1=True))
def test_qu_diagonal_makes_Q_positive_definite_for_every_assumption1_digraph(g: Graph) -> None:
    # What is true for every digraph meeting Assumption 1 (Qu's M-matrix lemma): with
    # eta = H^-1 1 and zeta = H^-T 1, P = diag(zeta / eta) gives P H + H^T P > 0, since
    # (P H + H^T P) eta = P 1 + H^T zeta = zeta/eta + 1 > 0 with eta > 0 for a symmetric
    # Z-matrix: an M-matrix. (The printed P = diag(1/theta) gives Q theta = 1/theta + H^T 1,
    # and the column sums of H can be negative on a digraph: see the two tests below.)
    H = g.laplacian + np.diag(g.pinning)
    eta = np.linalg.solve(H, np.ones(g.count))
    zeta = np.linalg.solve(H.T, np.ones(g.count))
    assert np.all(eta > 0) and np.all(zeta > 0)
    P = np.diag(zeta / eta)
    assert np.linalg.eigvalsh(P @ H + H.T @ P)[0] > 0


@pytest.mark.parametrize("n", [1, 2, 3, 6, 10, 30])
def test_lemma1_holds_for_chains(n: int) -> None:
    lem = Graph.chain(n).lemma1()
    # H = I - subdiagonal: theta_1 = 1, theta_i = 1 + theta_(i-1), so theta = [1, 2, ..., n]
    np.testing.assert_allclose(lem.theta, np.arange(1, n + 1), rtol=1e-12)
    assert lem.holds and lem.lambda_min_Q > 0


def test_lemma1_chain_of_two_hand_value() -> None:
    # H = [[1, 0], [-1, 1]], P = diag(1, 1/2): Q = [[2, -1/2], [-1/2, 1]],
    # eigenvalues (3 +- sqrt(2)) / 2, lambda_min = 0.792893
    lem = Graph.chain(2).lemma1()
    np.testing.assert_allclose(lem.Q, [[2.0, -0.5], [-0.5, 1.0]], atol=1e-14)
    assert lem.lambda_min_Q == pytest.approx((3 - np.sqrt(2)) / 2, rel=1e-12)


def test_lemma1_as_printed_fails_for_a_weighted_two_vehicle_digraph() -> None:
    """Lemma 1 as printed is false: Assumption 1 holds, Q = P H + H^T P is indefinite.

    Vehicle 2 pinned, 2 -> 1 with a_12 = 10, 1 -> 2 with a_21 = 1:
        H = L + B = [[10, -10], [-1, 2]],   theta = H^-1 1 = [1.2, 1.1]  (10 t1 - 10 t2 = 1,
        -t1 + 2 t2 = 1),  P = diag(1/1.2, 1/1.1),
        Q = [[20/1.2, -10/1.2 - 1/1.1], [., 4/1.1]] = [[16.667, -9.242], [-9.242, 3.636]],
        det Q = 60.606 - 85.422 < 0: lambda_min(Q) = -1.1564.
    The code computes the printed quantities correctly and reports ``holds = False``.
    """
    g = Graph.from_edges(2, [[1, 2, 10.0], [2, 1]], pinned=[2])
    g.validate()  # Assumption 1 holds
    lem = g.lemma1()
    np.testing.assert_allclose(lem.theta, [1.2, 1.1], rtol=1e-12)
    np.testing.assert_allclose(lem.Q, [[50 / 3, -10 / 1.2 - 1 / 1.1], [-10 / 1.2 - 1 / 1.1, 4 / 1.1]])
    assert lem.lambda_min_Q == pytest.approx(-1.1564, abs=1e-4)
    assert not lem.holds


def test_lemma1_as_printed_fails_for_a_unit_weight_three_vehicle_digraph() -> None:
    """Exact arithmetic: a_12 = a_13 = a_21 = a_23 = a_31 = 1, vehicle 2 pinned.

    H = [[2, -1, -1], [-1, 3, -1], [-1, 0, 1]], theta = [8, 6, 9]; det Q < 0 (computed in
    fractions below), so Q is not positive definite although Assumption 1 holds.
    """
    g = Graph.from_edges(3, [[1, 2], [1, 3], [2, 1], [2, 3], [3, 1]], pinned=[2])
    g.validate()
    lem = g.lemma1()
    np.testing.assert_allclose(lem.theta, [8.0, 6.0, 9.0], rtol=1e-12)
    H = [[Fraction(2), Fraction(-1), Fraction(-1)], [Fraction(-1), Fraction(3), Fraction(-1)],
         [Fraction(-1), Fraction(0), Fraction(1)]]
    p = [Fraction(1, 8), Fraction(1, 6), Fraction(1, 9)]
    Q = [[p[i] * H[i][j] + p[j] * H[j][i] for j in range(3)] for i in range(3)]
    det = (Q[0][0] * (Q[1][1] * Q[2][2] - Q[1][2] * Q[2][1])
           - Q[0][1] * (Q[1][0] * Q[2][2] - Q[1][2] * Q[2][0])
           + Q[0][2] * (Q[1][0] * Q[2][1] - Q[1][1] * Q[2][0]))
    assert det < 0  # -0.000386: one negative eigenvalue (the 2x2 leading minors are > 0)
    assert Q[0][0] > 0 and Q[0][0] * Q[1][1] - Q[0][1] * Q[1][0] > 0
    assert lem.lambda_min_Q < 0 and not lem.holds


@settings(max_examples=60, deadline=None)
@given(g=digraphs(assumption1=True, max_n=5), k=st.integers(1, 4))
def test_replicate_is_block_diagonal(g: Graph, k: int) -> None:
    big = g.replicate(k)
    assert big.count == k * g.count
    np.testing.assert_array_equal(big.adjacency, np.kron(np.eye(k), g.adjacency))
    np.testing.assert_array_equal(big.pinning, np.tile(g.pinning, k))
    big.validate()
    np.testing.assert_allclose(big.lemma1().theta, np.tile(g.lemma1().theta, k), rtol=1e-10)
