"""Vehicles lost during an offline run (``simulate --lose VEHICLE@T``), with the graph repair.

At the first control tick at or after ``T`` the vehicle leaves the formation the way a silent
vehicle leaves the live loop: it is taken out of the graph (the same
:func:`~gcs_ptpf.core.repair.repair_graph` the live loop and the distributed agents call, on
the mission's graph and every vehicle lost so far), the law commands it nothing, in the
reference setpoint modes its reference stops where it is (an autopilot's failsafe Hold; in
``accel`` it coasts), and it is judged only up to that tick (its envelope, settling and
separation samples after it are dropped). ``repair=False`` drops the lost vehicle's edges
without repairing: the orphans' filters diverge, the negative control of the tests.
docs/graph-repair.md.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.law import FormationLaw
from gcs_ptpf.core.repair import graph_record, repair_graph
from gcs_ptpf.core.topology import Graph
from gcs_ptpf.metrics import MetricsAccumulator

#: per-vehicle accumulator rows frozen at a vehicle's loss (MetricsAccumulator attributes)
JUDGED_ROWS = ("max_xi1", "max_xi2", "violations1", "violations2", "final_error", "min_distance",
               "collisions", "peak_accel", "raw_peak", "saturated", "nonfinite", "active_samples")


@dataclass(frozen=True)
class VehicleLoss:
    """Vehicle ``index`` (0-based) lost at mission time ``t`` [s]."""

    index: int
    t: float


def parse_loss(text: str, count: int) -> VehicleLoss:
    """``"3@15"`` -> vehicle 3 (1-based, as in missions) lost at 15 s; ValueError names what is
    wrong in one line."""
    vehicle, sep, at = text.partition("@")
    if not sep:
        raise ValueError(f"--lose {text!r}: expected VEHICLE@T, e.g. 3@15.0")
    try:
        number, t = int(vehicle), float(at)
    except ValueError:
        raise ValueError(f"--lose {text!r}: VEHICLE must be a whole number and T a time in s") from None
    if not 1 <= number <= count:
        raise ValueError(f"--lose {text!r}: vehicle {number} is not a vehicle number in 1..{count}")
    if not (math.isfinite(t) and t >= 0):
        raise ValueError(f"--lose {text!r}: T must be a time >= 0 s, got {at}")
    return VehicleLoss(number - 1, t)


def orphaned_graph(graph: Graph, lost: Sequence[int]) -> Graph:
    """``graph`` with the lost vehicles' edges and pins dropped and nothing repaired (may break
    Assumption 1: the negative control)."""
    gone = np.zeros(graph.count, dtype=bool)
    gone[list(lost)] = True
    keep = ~(gone[graph.receivers] | gone[graph.senders])
    return Graph(graph.receivers[keep], graph.senders[keep], graph.weights[keep],
                 np.where(gone, 0.0, graph.pinning), tuple(sorted(set(lost))))


class LossSchedule:
    """The losses of one run, driven by the simulator between chunks of ticks."""

    def __init__(self, losses: Sequence[VehicleLoss], graph: Graph, rate: float,
                 repair: bool = True) -> None:
        self.graph = graph
        self.repair = repair
        self.by_tick: dict[int, list[int]] = {}
        for loss in losses:
            k = math.ceil(loss.t * rate - 1e-9)
            self.by_tick.setdefault(k, []).append(loss.index)
        self.h = 1.0 / rate
        self.lost: list[int] = []
        self.lost_at: dict[int, float] = {}
        self.events: list[dict[str, Any]] = []
        self.history: list[dict[str, Any]] = []  # from the first loss on (a big graph's
        # record is a long list: not built for the runs that lose nobody)
        self._frozen: dict[int, dict[str, NDArray]] = {}

    def __bool__(self) -> bool:
        return bool(self.by_tick)

    def chunks(self, steps: int, chunk: int) -> Iterator[tuple[int, int]]:
        """Tick ranges [k0, k1) of at most ``chunk`` ticks, split at every loss tick."""
        cuts = sorted({0, steps, *(k for k in self.by_tick if 0 < k < steps)})
        for a, b in itertools.pairwise(cuts):
            for k0 in range(a, b, chunk):
                yield k0, min(b, k0 + chunk)

    def apply(self, k0: int, law: FormationLaw, acc: MetricsAccumulator, judged: NDArray[np.bool_],
              reference_velocity: NDArray[np.float64]) -> bool:
        """The losses due at tick ``k0``, before it runs: graph, judging, hold. True when the
        law's arrays changed (the caller re-reads them)."""
        new = [i for i in self.by_tick.get(k0, []) if i not in self.lost]
        if not new:
            return False
        t = k0 * self.h
        for i in new:
            self.lost.append(i)
            self.lost_at[i] = t
            self._frozen[i] = {name: getattr(acc, name)[i].copy() for name in JUDGED_ROWS}
            self._frozen[i]["vehicle_samples"] = np.array(k0)
            self.events.append({"kind": "vehicle_out", "vehicle": i + 1, "t": round(t, 6),
                                "reason": "lost (simulated)"})
        judged[self.lost] = False
        reference_velocity[self.lost] = 0.0  # the reference holds where it is
        if len(self.lost) == self.graph.count:  # nobody left: nothing to repair, none commanded
            law.arrays.active = np.zeros_like(law.arrays.active)
            return True
        if self.repair:
            rep = repair_graph(self.graph, self.lost)
            law.replace_graph(rep)
            self.events.append({"kind": "graph_repair", "t": round(t, 6), **rep.event()})
            g = rep.graph
        else:
            g = orphaned_graph(self.graph, self.lost)
            law.replace_graph(g, validate=False)
        if not self.history:
            self.history.append(graph_record(0.0, self.graph))
        self.history.append(graph_record(t, g))
        return True

    def finish(self, acc: MetricsAccumulator, steps: int) -> NDArray[np.bool_]:
        """Restore the lost vehicles' judged rows as they were at their loss; returns the
        vehicles that completed the run (for ``acc.result``)."""
        acc.vehicle_samples[:] = steps
        for i, rows in self._frozen.items():
            for name in JUDGED_ROWS:
                getattr(acc, name)[i] = rows[name]
            acc.vehicle_samples[i] = int(rows["vehicle_samples"])
        completed = np.ones(self.graph.count, dtype=bool)
        completed[self.lost] = False
        return completed

    def report(self, metrics: dict[str, Any]) -> None:
        """The losses into metrics.json: ``graph`` (the graph in force from each time on),
        ``events`` and ``vehicles_out`` as the live loop writes them."""
        metrics["graph"] = self.history
        metrics["graph_repair"] = "on" if self.repair else "off (negative control)"
        metrics["events"] = self.events
        metrics["vehicles_out"] = [{"vehicle": i + 1, "reason": "lost (simulated)",
                                    "t": self.lost_at[i]} for i in self.lost]
