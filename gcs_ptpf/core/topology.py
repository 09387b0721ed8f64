"""The directed communication graph, its pinning, Assumption 1 and Lemma 1.

Convention (paper, "Algebraic graph theory"): ``a_ij > 0`` iff agent ``i`` *receives* from
agent ``j`` (edge ``j -> i``); ``b_i = 1`` iff agent ``i`` sees the leader reference P_d.
Vehicles are numbered 1..N in mission files and messages, 0..N-1 in arrays.

For the filters each agent needs only its in-neighbours, so besides the dense matrices the graph
keeps a padded in-neighbour table ``(N, k_max)`` of indices and weights: the neighbour sums of
(12)-(14) are then one gather and one sum, O(edges), for any N, and the same table row is what a
distributed agent subscribes to.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


class TopologyError(ValueError):
    """The graph violates a structural requirement (names the vehicles concerned)."""


@dataclass(frozen=True)
class Graph:
    """A weighted directed graph with pinning gains, for N agents, stored as an edge list.

    ``receivers[e] = i``, ``senders[e] = j`` and ``weights[e] = a_ij`` (0-based); dense
    matrices are built on demand only (Lemma 1, small N), so 10^4 agents cost O(edges).
    """

    receivers: NDArray[np.int64]
    senders: NDArray[np.int64]
    weights: NDArray[np.float64]
    pinning: NDArray[np.float64]  # (N,), b_i
    #: 0-based vehicles taken out of the graph (lost in flight, :mod:`gcs_ptpf.core.repair`):
    #: they keep their index (N is unchanged) but have no edges and no pinning, and Assumption 1
    #: is asked of the others only
    lost: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        r, s, w, b = self.receivers, self.senders, self.weights, self.pinning
        n = b.shape[0]
        if b.ndim != 1:
            raise TopologyError(f"pinning must be a vector, got shape {b.shape}")
        if any(not 0 <= v < n for v in self.lost) or len(set(self.lost)) != len(self.lost):
            raise TopologyError(f"lost vehicles must be distinct indices in 0..{n - 1}")
        if self.lost:
            gone = np.zeros(n, dtype=bool)
            gone[list(self.lost)] = True
            if (r.size and np.any(gone[r] | gone[s])) or np.any(b[gone] > 0):
                raise TopologyError("a lost vehicle cannot keep edges or pinning")
        if not (r.shape == s.shape == w.shape) or r.ndim != 1:
            raise TopologyError("receivers, senders and weights must be equal-length vectors")
        if r.size and (r.min() < 0 or r.max() >= n or s.min() < 0 or s.max() >= n):
            raise TopologyError(f"edge endpoints must be vehicle indices in 0..{n - 1}")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise TopologyError("edge weights and pinning must be finite")
        if np.any(w <= 0) or np.any(b < 0):
            raise TopologyError("edge weights must be > 0 and pinning gains >= 0")
        loops = r == s
        if np.any(loops):
            bad = sorted({int(i) + 1 for i in r[loops]})
            raise TopologyError(f"self-loops are not allowed (a_ii = 0): vehicles {bad}")
        key = r * n + s
        if np.unique(key).size != key.size:
            raise TopologyError("an edge is given twice")

    # --- construction -------------------------------------------------------------------

    @classmethod
    def from_edges(
        cls, count: int, edges: Iterable[Sequence[float]], pinned: Iterable[int]
    ) -> Graph:
        """Build from 1-based ``[receiver, sender]`` or ``[receiver, sender, weight]`` edges."""
        rec: list[int] = []
        snd: list[int] = []
        wts: list[float] = []
        seen: set[tuple[int, int]] = set()
        for k, edge in enumerate(edges):
            if not isinstance(edge, list | tuple) or len(edge) not in (2, 3):
                raise TopologyError(f"edge {k} must be [receiver, sender] or [receiver, sender, weight]")
            i, j = int(edge[0]), int(edge[1])
            w = float(edge[2]) if len(edge) == 3 else 1.0
            for name, v in (("receiver", i), ("sender", j)):
                if not 1 <= v <= count:
                    raise TopologyError(f"edge {k}: {name} {v} is not a vehicle number in 1..{count}")
            if i == j:
                raise TopologyError(f"edge {k}: vehicle {i} cannot receive from itself")
            if not (np.isfinite(w) and w > 0):
                raise TopologyError(f"edge {k}: weight must be > 0, got {w}")
            if (i, j) in seen:
                raise TopologyError(f"edge {k}: {i} <- {j} is given twice")
            seen.add((i, j))
            rec.append(i - 1)
            snd.append(j - 1)
            wts.append(w)
        b = np.zeros(count)
        for v in pinned:
            if not 1 <= int(v) <= count:
                raise TopologyError(f"pinned vehicle {v} is not a vehicle number in 1..{count}")
            b[int(v) - 1] = 1.0
        return cls(np.array(rec, dtype=np.int64), np.array(snd, dtype=np.int64),
                   np.array(wts, dtype=float), b)

    @classmethod
    def from_adjacency(cls, adjacency: ArrayLike, pinning: ArrayLike) -> Graph:
        """Build from a dense ``a_ij`` matrix (i receives from j) and pinning gains."""
        a = np.asarray(adjacency, dtype=float)
        if a.ndim != 2 or a.shape[0] != a.shape[1]:
            raise TopologyError(f"adjacency must be square, got shape {a.shape}")
        if np.any(a < 0):
            raise TopologyError("adjacency weights must be >= 0")
        r, s = np.nonzero(a)
        return cls(r.astype(np.int64), s.astype(np.int64), a[r, s], np.asarray(pinning, dtype=float))

    @classmethod
    def chain(cls, count: int) -> Graph:
        """1 <- P_d, 2 <- 1, 3 <- 2, ...: the simplest graph satisfying Assumption 1."""
        r = np.arange(1, count, dtype=np.int64)
        b = np.zeros(count)
        b[0] = 1.0
        return cls(r, r - 1, np.ones(count - 1), b)

    def replicate(self, copies: int) -> Graph:
        """``copies`` disjoint copies (block-diagonal): a batch of independent swarms."""
        n = self.count
        off = (np.arange(copies, dtype=np.int64) * n)[:, None]
        return Graph(
            (self.receivers[None, :] + off).ravel(),
            (self.senders[None, :] + off).ravel(),
            np.tile(self.weights, copies),
            np.tile(self.pinning, copies),
            tuple(int(v) + c * n for c in range(copies) for v in self.lost),
        )

    # --- derived quantities ------------------------------------------------------------

    @property
    def count(self) -> int:
        return self.pinning.shape[0]

    @property
    def adjacency(self) -> NDArray[np.float64]:
        """Dense a_ij (N, N); for small graphs (design check, tests)."""
        a = np.zeros((self.count, self.count))
        a[self.receivers, self.senders] = self.weights
        return a

    @property
    def in_degree(self) -> NDArray[np.float64]:
        """D_i = sum_j a_ij (the in-degree matrix's diagonal)."""
        return np.asarray(np.bincount(self.receivers, weights=self.weights, minlength=self.count),
                          dtype=np.float64)

    @property
    def laplacian(self) -> NDArray[np.float64]:
        """L = D - A (dense)."""
        return np.diag(self.in_degree) - self.adjacency

    def in_neighbours(self, i: int) -> NDArray[np.int64]:
        """0-based indices j with a_ij > 0, ascending."""
        return np.sort(self.senders[self.receivers == i])

    def in_weights(self, i: int) -> dict[int, float]:
        """{j: a_ij} over agent i's in-neighbours."""
        m = self.receivers == i
        return {int(j): float(w) for j, w in zip(self.senders[m], self.weights[m], strict=True)}

    def neighbour_table(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Padded in-neighbour table: indices (N, k) and weights (N, k), padding weight 0.

        ``sum_j a_ij x_j == (w[:, :, None] * x[idx]).sum(1)`` for any (N, 3) array x; the
        neighbours of each row are in ascending order (the per-agent form sums in that order).
        """
        n = self.count
        order = np.lexsort((self.senders, self.receivers))
        r, s, w = self.receivers[order], self.senders[order], self.weights[order]
        counts = np.bincount(r, minlength=n)
        k = max(int(counts.max()) if counts.size else 0, 1)
        idx = np.zeros((n, k), dtype=np.int64)
        wt = np.zeros((n, k))
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot = np.arange(r.size) - starts[r]
        idx[r, slot] = s
        wt[r, slot] = w
        return idx, wt

    @property
    def active(self) -> NDArray[np.bool_]:
        """(N,) True for the vehicles in the graph, False for the :attr:`lost` ones."""
        m = np.ones(self.count, dtype=bool)
        m[list(self.lost)] = False
        return m

    def unreachable(self) -> list[int]:
        """1-based vehicles with no directed path from a pinned vehicle (Assumption 1); the
        :attr:`lost` vehicles are not counted (they are out of the graph)."""
        n = self.count
        seen = self.pinning > 0
        seen[list(self.lost)] = True
        order = np.argsort(self.senders, kind="stable")
        snd, rec = self.senders[order], self.receivers[order]
        starts = np.searchsorted(snd, np.arange(n + 1))
        frontier = [int(j) for j in np.flatnonzero(seen)]
        while frontier:
            j = frontier.pop()
            for i in rec[starts[j] : starts[j + 1]]:
                if not seen[i]:
                    seen[i] = True
                    frontier.append(int(i))
        return [int(i) + 1 for i in np.flatnonzero(~seen)]

    def validate(self) -> None:
        """Raise :class:`TopologyError` unless Assumption 1 holds (for the vehicles not lost).

        Assumption 1 asks for a directed spanning tree and at least one pinned agent; for the
        pinned (leader-follower) filters what matters is that every agent is reachable from a
        pinned one, which makes L + B non-singular (Lemma 1).
        """
        if not np.any(self.pinning > 0):
            raise TopologyError("no vehicle is pinned: at least one must see the reference P_d")
        lost = self.unreachable()
        if lost:
            shown = ", ".join(map(str, lost[:20])) + (" ..." if len(lost) > 20 else "")
            raise TopologyError(
                f"Assumption 1 fails: vehicles {shown} cannot be reached from a pinned vehicle "
                "along the directed edges"
            )

    def lemma1(self) -> Lemma1:
        """Lemma 1 as printed, and the version that holds for every digraph meeting Assumption 1.

        Printed: theta = (L + B)^-1 1 > 0, P = diag(1/theta), Q = P(L + B) + (L + B)^T P > 0.
        The last claim is false for some digraphs (e.g. two vehicles, 2 pinned, a_12 = 10,
        a_21 = 1: lambda_min(Q) = -1.16); it holds for undirected (balanced) graphs. What holds
        for every non-singular M-matrix H = L + B (Qu's lemma) is P = diag(zeta_i / eta_i) with
        eta = H^-1 1 and zeta = H^-T 1; both are reported.
        """
        self.validate()
        H = self.laplacian + np.diag(self.pinning)
        if self.lost:  # the vehicles in the graph only (a lost one's row and column are empty)
            keep = np.flatnonzero(self.active)
            H = H[np.ix_(keep, keep)]
        theta = np.asarray(np.linalg.solve(H, np.ones(H.shape[0])), dtype=np.float64)
        P = np.diag(1.0 / theta)
        Q = P @ H + H.T @ P
        eig = np.linalg.eigvalsh(0.5 * (Q + Q.T))
        zeta = np.linalg.solve(H.T, np.ones(H.shape[0]))
        Pq = np.diag(zeta / theta)
        Qq = Pq @ H + H.T @ Pq
        eig_q = np.linalg.eigvalsh(0.5 * (Qq + Qq.T))
        return Lemma1(theta=theta, P=P, Q=Q, lambda_min_Q=float(eig[0]), P_qu=Pq,
                      lambda_min_Q_qu=float(eig_q[0]))


@dataclass(frozen=True)
class Lemma1:
    """The quantities of Lemma 1 (printed, and Qu's version valid for any digraph)."""

    theta: NDArray[np.float64]
    P: NDArray[np.float64]
    Q: NDArray[np.float64]
    lambda_min_Q: float
    P_qu: NDArray[np.float64]
    lambda_min_Q_qu: float

    @property
    def holds(self) -> bool:
        """Lemma 1 exactly as printed (P = diag(1/theta))."""
        return bool(np.all(self.theta > 0) and self.lambda_min_Q > 0)

    @property
    def holds_corrected(self) -> bool:
        """With P = diag(zeta/eta): true whenever Assumption 1 holds."""
        return bool(np.all(self.theta > 0) and self.lambda_min_Q_qu > 0)


def neighbour_sum(idx: NDArray[np.int64], w: NDArray[np.float64], x: ArrayLike) -> NDArray[np.float64]:
    """sum_j a_ij x_j for every agent, from the padded table of :meth:`Graph.neighbour_table`."""
    xs = np.asarray(x, dtype=float)
    if idx.shape[1] == 1:
        return w[:, 0:1] * xs[idx[:, 0]]
    return np.einsum("nk,nkd->nd", w, xs[idx])


def __getattr__(name: str) -> object:
    """``GraphRepair`` and ``repair_graph`` live in :mod:`gcs_ptpf.core.repair` (imported lazily:
    that module imports this one)."""
    if name in ("GraphRepair", "repair_graph"):
        from gcs_ptpf.core import repair

        return getattr(repair, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
