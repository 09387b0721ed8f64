"""Graph repair when vehicles are lost: keep Assumption 1 for the vehicles that remain.

Notation as in :mod:`gcs_ptpf.core.topology` (the paper's "Algebraic graph theory"): ``a_ij > 0``
iff vehicle ``i`` hears ``j`` (edge ``j -> i``), ``b_i > 0`` iff ``i`` is pinned (sees P_d).
Assumption 1 asks that every vehicle have a directed path from a pinned one; then ``L + B`` is a
non-singular M-matrix (Lemma 1) and every leader filter (12)-(13) converges to P_d.

Losing vehicle ``l`` drops every edge ``l -> i`` and ``j -> l`` and its pin. A survivor that
no longer has a path from a pinned vehicle is an *orphan*. The repair, in two passes:

1. **Edges.** Each orphan ``o`` that heard a lost vehicle ``l`` hears instead the survivors
   ``l`` heard, walking back through lost vehicles when ``l``'s in-neighbours were lost too
   (``S(l)``), each with the lost edge's weight ``a_ol``: ``o`` takes its information from
   where ``l`` took it. (A survivor ``o`` already heard keeps its own weight.)
2. **Pins.** If orphans remain, ``l``'s walk back reached a pinned lost vehicle (the leader's
   entry point is gone): the lowest-index orphan whose lost in-neighbour's walk did so is pinned
   with that vehicle's gain ``b``; reachability is recomputed and this repeats (so a survivor
   downstream of the new pin is not pinned as well).

Any orphan left then (possible only when the input graph itself broke Assumption 1) raises
:class:`~gcs_ptpf.core.topology.TopologyError`. Everything iterates in ascending index order
and depends on the *set* of lost vehicles only, so every agent of a distributed swarm given the
mission's graph and the same lost set computes the same repaired graph, bit for bit; call it
with the mission's original graph and all the vehicles lost so far.

The lost vehicles stay in the arrays (N unchanged) with no edges and no pin
(:attr:`Graph.lost`); the law keeps their filter state frozen and commands them nothing
(:meth:`gcs_ptpf.core.law.FormationLaw.replace_graph`). docs/graph-repair.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs_ptpf.core.topology import Graph, TopologyError


@dataclass(frozen=True)
class GraphRepair:
    """The outcome of :func:`repair_graph`; vehicles 0-based, edges as ``(from, to)``."""

    graph: Graph  # the graph in force after the repair (Assumption 1 validated)
    lost: tuple[int, ...]  # vehicles removed (all their edges and pinning dropped), ascending
    added: tuple[tuple[int, int], ...]  # (from, to) edges added: "to" now hears "from"
    removed: tuple[tuple[int, int], ...]  # (from, to) edges of the input graph dropped
    pinned: tuple[int, ...]  # survivors newly pinned to the leader
    #: survivors that had lost their path from a pinned vehicle before the repair
    orphaned: tuple[int, ...] = ()

    @property
    def changed(self) -> bool:
        return bool(self.added or self.removed or self.pinned)

    def event(self) -> dict[str, Any]:
        """The log record (event ``graph_repair``), vehicles 1-based as in mission files; an edge
        is ``{"from": j, "to": i}`` ("to" hears "from"), an added one with its weight a_ij."""
        g = self.graph
        return {
            "lost": [v + 1 for v in self.lost],
            "orphaned": [v + 1 for v in self.orphaned],
            "edges_added": [{"from": a + 1, "to": b + 1, "weight": g.in_weights(b)[a]}
                            for a, b in self.added],
            "edges_removed": [{"from": a + 1, "to": b + 1} for a, b in self.removed],
            "pinned": [{"vehicle": v + 1, "gain": float(g.pinning[v])} for v in self.pinned],
        }


def graph_record(t: float, graph: Graph) -> dict[str, object]:
    """One entry of metrics.json's ``graph`` history: the graph in force from mission time ``t``
    on, as a mission file writes it (``[topology]``: edges ``[receiver, sender, weight]``,
    1-based), with its lost vehicles."""
    order = np.lexsort((graph.senders, graph.receivers))
    return {
        "t": round(float(t), 6),
        "edges": [[int(graph.receivers[e]) + 1, int(graph.senders[e]) + 1, float(graph.weights[e])]
                  for e in order],
        "pinned": [int(v) + 1 for v in np.flatnonzero(graph.pinning > 0)],
        "lost": [v + 1 for v in graph.lost],
    }


def _edge_map(g: Graph) -> dict[tuple[int, int], float]:
    """{(receiver, sender): weight}, 0-based."""
    return {(int(i), int(j)): float(w) for i, j, w in zip(g.receivers, g.senders, g.weights,
                                                          strict=True)}


def _unreachable(n: int, edges: dict[tuple[int, int], float], pin: np.ndarray,
                 gone: np.ndarray) -> list[int]:
    """0-based survivors with no directed path from a pinned vehicle."""
    out: list[list[int]] = [[] for _ in range(n)]
    for i, j in sorted(edges):
        out[j].append(i)
    seen = (pin > 0) | gone
    frontier = [int(v) for v in np.flatnonzero(pin > 0)]
    while frontier:
        j = frontier.pop()
        for i in out[j]:
            if not seen[i]:
                seen[i] = True
                frontier.append(i)
    return [int(v) for v in np.flatnonzero(~seen)]


def repair_graph(graph: Graph, lost: Sequence[int]) -> GraphRepair:
    """Take the vehicles ``lost`` (0-based) out of ``graph`` and restore Assumption 1.

    ``graph`` should be the mission's graph (vehicles it already lists as lost are lost too);
    the result depends only on it and the set ``lost``. Raises :class:`TopologyError` naming
    the vehicles when no survivor is left or when some survivor cannot be reconnected.
    """
    n = graph.count
    for v in lost:
        if not 0 <= int(v) < n:
            raise TopologyError(f"lost vehicle {int(v) + 1} is not a vehicle number in 1..{n}")
    gone_set = sorted({int(v) for v in lost} | set(graph.lost))
    gone = np.zeros(n, dtype=bool)
    gone[gone_set] = True
    if gone.all():
        raise TopologyError(f"graph repair: all {n} vehicles are lost, no formation is left")
    original = _edge_map(graph)
    edges = {e: w for e, w in original.items() if not (gone[e[0]] or gone[e[1]])}
    removed = tuple(sorted((j, i) for (i, j) in original if (i, j) not in edges))
    pin = np.where(gone, 0.0, graph.pinning)

    heard: dict[int, list[int]] = {}  # receiver -> its senders in the input graph, ascending
    for i, j in sorted(original):
        heard.setdefault(i, []).append(j)

    def walk_back(lv: int) -> tuple[list[int], float]:
        """Survivors ``lv`` heard, through lost vehicles; and the largest pin among those lost."""
        survivors: set[int] = set()
        b_lost = 0.0
        seen = {lv}
        stack = [lv]
        while stack:
            k = stack.pop()
            b_lost = max(b_lost, float(graph.pinning[k]))
            for j in heard.get(k, []):
                if gone[j]:
                    if j not in seen:
                        seen.add(j)
                        stack.append(j)
                else:
                    survivors.add(j)
        return sorted(survivors), b_lost

    orphaned = _unreachable(n, edges, pin, gone)
    added: list[tuple[int, int]] = []
    pin_for: dict[int, float] = {}  # orphan -> pin gain it may take over
    for o in orphaned:
        for lv in (j for j in heard.get(o, []) if gone[j]):
            survivors, b_lost = walk_back(lv)
            for s in survivors:
                if s != o and (o, s) not in edges:
                    edges[(o, s)] = original[(o, lv)]
                    added.append((s, o))
            if b_lost > 0:
                pin_for[o] = max(pin_for.get(o, 0.0), b_lost)
    pinned: list[int] = []
    left = _unreachable(n, edges, pin, gone)
    while left:
        candidates = [o for o in left if o in pin_for]
        if not candidates:
            shown = ", ".join(str(v + 1) for v in left[:20]) + (" ..." if len(left) > 20 else "")
            raise TopologyError(
                f"graph repair: vehicles {shown} cannot be reconnected to a pinned vehicle after "
                f"losing {', '.join(str(v + 1) for v in gone_set)}"
            )
        o = candidates[0]
        pin[o] = pin_for[o]
        pinned.append(o)
        left = _unreachable(n, edges, pin, gone)

    keys = sorted(edges)
    repaired = Graph(
        np.array([i for i, _ in keys], dtype=np.int64),
        np.array([j for _, j in keys], dtype=np.int64),
        np.array([edges[k] for k in keys], dtype=float),
        pin,
        tuple(gone_set),
    )
    repaired.validate()
    return GraphRepair(
        graph=repaired,
        lost=tuple(gone_set),
        added=tuple(sorted(added)),
        removed=removed,
        pinned=tuple(sorted(pinned)),
        orphaned=tuple(orphaned),
    )
