"""Run metrics, the same for ``simulate``, ``run`` and ``replay``: one accumulator, one JSON.

The accumulator judges the states it is given: in the simulator the true states, in a live
run against mock vehicles the mock's ground truth, in a replay the recorded telemetry. It
recomputes ``xi`` from those states and the law's own filter outputs and virtual control, so a
ground station cannot grade itself on its own belief.

``metrics.json`` holds, per vehicle and axis, ``max_xi1`` and ``max_xi2`` (max |e|/rho over the
run), ``final_error`` (max |P - P_d - delta| after each axis' settling time) and ``rho_inf``; per
vehicle and obstacle ``min_distance`` and the obstacle's ``radius``; ``avoidance_intervals``; per
vehicle ``peak_accel``; ``violations`` (samples with |xi| >= 1) and ``collisions`` (samples with a
vehicle-obstacle distance below the radius); and a ``verdict`` block of the guarantees.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.controller import row_norms
from gcs_ptpf.core.jit import choose, kernel

AXES = ("x", "y", "z")


@kernel
def metrics_kernel(
    t: float, P: NDArray, Q: NDArray, q1: NDArray, v: NDArray, rho1: NDArray, rho2: NDArray,
    P_d: NDArray, u: NDArray, delta: NDArray, gamma: NDArray, settling_time: NDArray,
    P_ob: NDArray, radii: NDArray, max_xi1: NDArray, max_xi2: NDArray, violations1: NDArray,
    violations2: NDArray, final_error: NDArray, min_distance: NDArray, collisions: NDArray,
    peak_accel: NDArray,
) -> None:
    """Fold one sample into the running maxima and counts, in place.

    xi is recomputed from the given states (15): ``|P - q1 - delta| / rho1`` and
    ``|Q - v - gamma| / rho2``; NaN counts as a violation and as an infinite xi.
    """
    xi1 = np.abs(P - q1 - delta) / rho1
    xi2 = np.abs(Q - v - gamma) / rho2
    xi1 = np.where(np.isnan(xi1), np.inf, xi1)
    xi2 = np.where(np.isnan(xi2), np.inf, xi2)
    max_xi1[:] = np.maximum(max_xi1, xi1)
    max_xi2[:] = np.maximum(max_xi2, xi2)
    violations1 += np.where(xi1 >= 1.0, 1, 0)
    violations2 += np.where(xi2 >= 1.0, 1, 0)
    settled = t >= settling_time
    if settled.any():
        err = np.abs(P - P_d - delta)
        final_error[:] = np.where(settled, np.maximum(final_error, err), final_error)
    peak_accel[:] = np.maximum(peak_accel, row_norms(u))
    m = P_ob.shape[0]
    if m > 0:
        n = P.shape[0]
        rel = P.reshape(n, 1, 3) - P_ob.reshape(1, m, 3)
        d = np.sqrt((rel * rel).sum(axis=2))
        min_distance[:] = np.minimum(min_distance, d)
        collisions += np.where(d < radii.reshape(1, m), 1, 0)


@dataclass
class MetricsAccumulator:
    """Running maxima and counts over a run; :meth:`update` once per control sample."""

    delta: NDArray[np.float64]  # (N, 3)
    gamma: NDArray[np.float64]  # (N, 3)
    rho_inf: NDArray[np.float64]  # (3,) position envelope's rho_inf
    settling_time: NDArray[np.float64]  # (3,) position envelope's T
    radii: NDArray[np.float64]  # (M,)
    a_max: float = math.inf
    track_intervals: bool = True
    vehicle_numbers: list[int] | None = None
    samples: int = 0
    t_first: float = math.nan
    t_last: float = math.nan

    def __post_init__(self) -> None:
        n, m = self.delta.shape[0], self.radii.shape[0]
        self.max_xi1 = np.zeros((n, 3))
        self.max_xi2 = np.zeros((n, 3))
        self.violations1 = np.zeros((n, 3), dtype=np.int64)
        self.violations2 = np.zeros((n, 3), dtype=np.int64)
        self.final_error = np.full((n, 3), -np.inf)
        self.min_distance = np.full((n, m), np.inf)
        self.collisions = np.zeros((n, m), dtype=np.int64)
        self.peak_accel = np.zeros(n)
        self.raw_peak = np.zeros(n)  # |u| before saturation
        self.saturated = np.zeros(n, dtype=np.int64)
        self.nonfinite = np.zeros(n, dtype=np.int64)
        self._active = np.zeros((n, m), dtype=bool)
        self._since = np.zeros((n, m))
        self.intervals: list[dict[str, Any]] = []
        self.active_samples = np.zeros((n, m), dtype=np.int64)
        if self.vehicle_numbers is None:
            self.vehicle_numbers = list(range(1, n + 1))
        if self.radii.size == 0 or m == 0:
            self._no_obstacles = np.zeros((0, 3))
        else:
            self._no_obstacles = np.full((m, 3), np.inf)  # no positions given: nothing is near

    def update(
        self,
        t: float,
        P: NDArray[np.float64],
        Q: NDArray[np.float64],
        q1: NDArray[np.float64],
        v: NDArray[np.float64],
        rho1: NDArray[np.float64],
        rho2: NDArray[np.float64],
        P_d: NDArray[np.float64],
        u: NDArray[np.float64],
        obstacle_positions: NDArray[np.float64] | None = None,
        avoid_active: NDArray[np.bool_] | None = None,
        saturated: NDArray[np.bool_] | None = None,
        nonfinite: NDArray[np.bool_] | None = None,
        raw_norm: NDArray[np.float64] | None = None,
    ) -> None:
        """Fold one sample in. States are (N, 3) in the mission frame."""
        if self.samples == 0:
            self.t_first = t
        self.t_last = t
        self.samples += 1
        obs = self._no_obstacles if obstacle_positions is None else obstacle_positions
        choose(metrics_kernel, P.shape[0])(
            t, P, Q, q1, v, rho1, rho2, P_d, u, self.delta, self.gamma, self.settling_time, obs,
            self.radii, self.max_xi1, self.max_xi2, self.violations1, self.violations2,
            self.final_error, self.min_distance, self.collisions, self.peak_accel,
        )
        if raw_norm is not None:
            np.maximum(self.raw_peak, raw_norm, out=self.raw_peak)
        if saturated is not None and saturated.size:
            self.saturated += saturated
        if nonfinite is not None and nonfinite.size:
            self.nonfinite += nonfinite
        if avoid_active is not None and avoid_active.size:
            self.active_samples += avoid_active
            if self.track_intervals:
                changed = avoid_active != self._active
                if changed.any():
                    for i, b in np.argwhere(changed):
                        if avoid_active[i, b]:
                            self._since[i, b] = t
                        else:
                            self._close_interval(int(i), int(b), t)
                    self._active = avoid_active.copy()

    def fold_activity(self, ts: NDArray[np.float64], hist: NDArray[np.bool_]) -> None:
        """Fold a block of per-sample active-pair flags (K, N, M) into the intervals."""
        prev = np.concatenate([self._active[None], hist[:-1]], axis=0)
        for k, i, b in np.argwhere(hist != prev):
            if hist[k, i, b]:
                self._since[i, b] = ts[k]
            else:
                self._close_interval(int(i), int(b), float(ts[k]))
        self._active = hist[-1].copy()
        self.t_last = float(ts[-1])

    def _close_interval(self, i: int, b: int, t: float) -> None:
        assert self.vehicle_numbers is not None
        self.intervals.append(
            {"vehicle": self.vehicle_numbers[i], "obstacle": b + 1,
             "start": float(self._since[i, b]), "end": float(t)}
        )

    def result(self) -> dict[str, Any]:
        """The metrics as a JSON-ready dict (see module doc)."""
        if self.track_intervals:
            for i, b in np.argwhere(self._active):
                self._close_interval(int(i), int(b), self.t_last)
            self._active[:] = False
        n, m = self.min_distance.shape
        assert self.vehicle_numbers is not None
        final = np.where(np.isfinite(self.final_error), self.final_error, np.nan)
        vehicles = []
        for i in range(n):
            vehicles.append({
                "vehicle": self.vehicle_numbers[i],
                "max_xi1": _axes(self.max_xi1[i]),
                "max_xi2": _axes(self.max_xi2[i]),
                "final_error": _axes(final[i]),
                "rho_inf": _axes(self.rho_inf),
                "peak_accel": _num(self.peak_accel[i]),
                "raw_peak_accel": _num(self.raw_peak[i]),
                "violations": int(self.violations1[i].sum() + self.violations2[i].sum()),
                "saturated_samples": int(self.saturated[i]),
                "nonfinite_commands": int(self.nonfinite[i]),
                "obstacles": [
                    {"obstacle": b + 1, "min_distance": _num(self.min_distance[i, b]),
                     "radius": _num(self.radii[b]), "collision_samples": int(self.collisions[i, b]),
                     "avoidance_samples": int(self.active_samples[i, b])}
                    for b in range(m)
                ],
            })
        settled = bool(np.all(np.isfinite(self.final_error)))
        final_ok = settled and bool(np.all(self.final_error < self.rho_inf))
        violations = int(self.violations1.sum() + self.violations2.sum())
        collisions = int(self.collisions.sum())
        peak = float(self.peak_accel.max()) if n else 0.0
        return {
            "samples": self.samples,
            "t_start": _num(self.t_first),
            "t_end": _num(self.t_last),
            "vehicles": vehicles,
            "violations": violations,
            "violations_position": int(self.violations1.sum()),
            "violations_velocity": int(self.violations2.sum()),
            "collisions": collisions,
            "avoidance_intervals": self.intervals,
            "max_xi1": _num(self.max_xi1.max()) if n else None,
            "max_xi2": _num(self.max_xi2.max()) if n else None,
            "peak_accel": _num(peak),
            "raw_peak_accel": _num(float(self.raw_peak.max()) if n else 0.0),
            "verdict": {
                "envelopes_held": violations == 0,
                "settled_within_rho_inf": final_ok,
                "settling_reached": settled,
                "collision_free": collisions == 0,
                "within_a_max": bool(peak <= self.a_max * (1 + 1e-9)) if math.isfinite(self.a_max) else True,
                "all_finite": int(self.nonfinite.sum()) == 0,
            },
        }


def _num(x: float) -> float | None:
    x = float(x)
    return None if math.isnan(x) else (x if math.isfinite(x) else (1e308 if x > 0 else -1e308))


def _axes(a: NDArray[np.float64]) -> dict[str, float | None]:
    return {ax: _num(a[k]) for k, ax in enumerate(AXES)}


def write_metrics(metrics: dict[str, Any], path: str | Path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return p
