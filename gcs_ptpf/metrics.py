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

import contextlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.controller import row_norms
from gcs_ptpf.core.jit import choose, kernel
from gcs_ptpf.core.obstacles import KINDS, ObstacleArrays, axis_distance
from gcs_ptpf.core.separation import BRUTE_PAIRS, separation_kernel

AXES = ("x", "y", "z")


@kernel
def metrics_kernel(
    t: float, P: NDArray, Q: NDArray, q1: NDArray, v: NDArray, rho1: NDArray, rho2: NDArray,
    P_d: NDArray, u: NDArray, delta: NDArray, gamma: NDArray, settling_time: NDArray,
    ob: ObstacleArrays, max_xi1: NDArray, max_xi2: NDArray, violations1: NDArray,
    violations2: NDArray, final_error: NDArray, min_distance: NDArray, collisions: NDArray,
    peak_accel: NDArray,
) -> None:
    """Fold one sample into the running maxima and counts, in place.

    xi is recomputed from the given states (15): ``|P - q1 - delta| / rho1`` and
    ``|Q - v - gamma| / rho2``; NaN counts as a violation and as an infinite xi. Obstacles
    ``ob`` (at this instant): ``min_distance`` is to each one's axis segment (a sphere: its
    centre), a collision a sample inside its capsule (distance < radius; docs/obstacles.md).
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
    m = ob.position.shape[0]
    if m > 0:
        d = axis_distance(P, ob)
        min_distance[:] = np.minimum(min_distance, d)
        collisions += np.where(d < ob.radius.reshape(1, m), 1, 0)


@kernel
def oscillation_kernel(t: float, u: NDArray, u_last: NDArray, a_max: float, t_settle: float,
                       osc: NDArray) -> None:
    """Fold one tick's commands into the oscillation counts ``osc`` (3, N), in place.

    After the last settling time ``t_settle``: ``osc[0]`` ticks, ``osc[1]`` ticks with
    ``|u| >= 0.95 a_max`` (a limit cycle saturates), ``osc[2]`` the sum of ``|u - u_last|^2``
    (the chatter: divide by ticks and dt^2 for the mean squared jerk). ``u_last`` becomes ``u``.
    """
    if t >= t_settle:
        un = np.sqrt((u * u).sum(axis=1))
        du = u - u_last
        osc[0] += 1.0
        osc[1] += np.where(un >= 0.95 * a_max, 1.0, 0.0)
        osc[2] += (du * du).sum(axis=1)
    u_last[:] = u


#: saturated share of the ticks after settling above which the verdict fails (a limit cycle)
SATURATION_LIMIT = 0.05


def oscillation_summary(osc: NDArray[np.float64], dt: float) -> dict[str, Any]:
    """``saturated_fraction`` and ``chatter_rms_jerk`` (m/s^3) from :func:`oscillation_kernel`'s counts."""
    ticks = float(osc[0].sum())
    if ticks <= 0 or not dt > 0:
        return {"saturated_fraction": None, "chatter_rms_jerk": None, "settled_ticks": 0}
    return {
        "saturated_fraction": float(osc[1].sum() / ticks),
        "chatter_rms_jerk": float(math.sqrt(osc[2].sum() / ticks) / dt),
        "settled_ticks": int(ticks),
    }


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
    # vehicle-vehicle separation (docs/separation.md): the mission's vehicles.radius,
    # .separation, .airborne_height; groups (N,) of vehicles that see each other (None: one)
    vehicle_radius: float = 0.5
    separation: float = 1.5
    airborne_height: float = -math.inf
    groups: NDArray[np.int64] | None = None
    #: (M,) the obstacles' heights and kinds (cylinders: gcs_ptpf.core.obstacles); None: spheres
    obstacle_heights: NDArray[np.float64] | None = None
    obstacle_kinds: NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        n, m = self.delta.shape[0], self.radii.shape[0]
        self.sep = SeparationAccumulator(n, self.vehicle_radius, self.separation,
                                         self.airborne_height, self.groups)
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
        self.vehicle_samples = np.zeros(n, dtype=np.int64)  # samples each vehicle was judged on
        self.osc = np.zeros((3, n))  # oscillation counts (oscillation_kernel)
        self.u_last = np.zeros((n, 3))
        self.dt = math.nan  # control period, for the chatter figure (set by the driver)
        if self.vehicle_numbers is None:
            self.vehicle_numbers = list(range(1, n + 1))
        if self.radii.size == 0 or m == 0:
            self._no_obstacles = np.zeros((0, 3))
        else:
            self._no_obstacles = np.full((m, 3), np.inf)  # no positions given: nothing is near
        self.radii = np.ascontiguousarray(self.radii, dtype=float)
        self.obstacle_heights = (np.zeros(m) if self.obstacle_heights is None
                                 else np.ascontiguousarray(self.obstacle_heights, dtype=float))
        self.obstacle_kinds = (np.zeros(m, dtype=np.int64) if self.obstacle_kinds is None
                               else np.ascontiguousarray(self.obstacle_kinds, dtype=np.int64))
        self._still = np.zeros((m, 3))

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
        active: NDArray[np.bool_] | None = None,
    ) -> None:
        """Fold one sample in. States are (N, 3) in the mission frame.

        ``active`` (N,): only these vehicles are judged by this sample (a vehicle out of the
        loop, lost or on hold, is not scored on a frozen or abandoned state); default all."""
        if self.samples == 0:
            self.t_first = t
        self.t_last = t
        self.samples += 1
        obs = self._obstacles(self._no_obstacles if obstacle_positions is None else obstacle_positions)
        self.sep.update(t, P, active)
        if active is not None and not active.all():
            self._update_rows(np.flatnonzero(active), t, P, Q, q1, v, rho1, rho2, P_d, u, obs,
                              avoid_active, saturated, nonfinite, raw_norm)
            return
        self.vehicle_samples += 1
        self._oscillation(t, u)
        choose(metrics_kernel, P.shape[0])(
            t, P, Q, q1, v, rho1, rho2, P_d, u, self.delta, self.gamma, self.settling_time, obs,
            self.max_xi1, self.max_xi2, self.violations1, self.violations2,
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

    def _obstacles(self, positions: NDArray[np.float64]) -> ObstacleArrays:
        """The obstacles at positions (M, 3) as the kernels take them."""
        assert self.obstacle_heights is not None and self.obstacle_kinds is not None
        return ObstacleArrays(np.ascontiguousarray(positions, dtype=float), self._still, self.radii,
                              self.obstacle_heights, self.obstacle_kinds)

    def _update_rows(self, idx: NDArray[np.int64], t: float, P: NDArray, Q: NDArray, q1: NDArray,
                     v: NDArray, rho1: NDArray, rho2: NDArray, P_d: NDArray, u: NDArray,
                     obs: ObstacleArrays, avoid_active: NDArray[np.bool_] | None,
                     saturated: NDArray[np.bool_] | None, nonfinite: NDArray[np.bool_] | None,
                     raw_norm: NDArray[np.float64] | None) -> None:
        """:meth:`update` for the vehicles ``idx`` only (the others' maxima and counts stay)."""
        self.vehicle_samples[idx] += 1
        if idx.size:
            osc, ul = np.ascontiguousarray(self.osc[:, idx]), np.ascontiguousarray(self.u_last[idx])
            self._oscillation(t, np.ascontiguousarray(u[idx]), osc, ul)
            self.osc[:, idx], self.u_last[idx] = osc, ul
        if avoid_active is not None and avoid_active.size and self.track_intervals:
            # an out vehicle's open avoidance intervals close where it left
            gone = np.setdiff1d(np.arange(self.delta.shape[0]), idx)
            for i, b in np.argwhere(self._active[gone]):
                self._close_interval(int(gone[i]), int(b), t)
                self._active[gone[i], b] = False
        if idx.size == 0:
            return
        sub = [a[idx] for a in (self.max_xi1, self.max_xi2, self.violations1, self.violations2,
                                self.final_error, self.min_distance, self.collisions, self.peak_accel)]
        choose(metrics_kernel, idx.size)(
            t, np.ascontiguousarray(P[idx]), np.ascontiguousarray(Q[idx]), np.ascontiguousarray(q1[idx]),
            np.ascontiguousarray(v[idx]), rho1, rho2, P_d, np.ascontiguousarray(u[idx]),
            self.delta[idx], self.gamma[idx], self.settling_time, obs, *sub)
        (self.max_xi1[idx], self.max_xi2[idx], self.violations1[idx], self.violations2[idx],
         self.final_error[idx], self.min_distance[idx], self.collisions[idx], self.peak_accel[idx]) = sub
        if raw_norm is not None:
            self.raw_peak[idx] = np.maximum(self.raw_peak[idx], raw_norm[idx])
        if saturated is not None and saturated.size:
            self.saturated[idx] += saturated[idx]
        if nonfinite is not None and nonfinite.size:
            self.nonfinite[idx] += nonfinite[idx]
        if avoid_active is not None and avoid_active.size:
            self.active_samples[idx] += avoid_active[idx]
            if self.track_intervals:
                for i, b in np.argwhere(avoid_active[idx] != self._active[idx]):
                    r = int(idx[i])
                    if avoid_active[r, b]:
                        self._since[r, b] = t
                    else:
                        self._close_interval(r, int(b), t)
                    self._active[r, b] = avoid_active[r, b]

    def _oscillation(self, t: float, u: NDArray, osc: NDArray | None = None,
                     u_last: NDArray | None = None) -> None:
        if not math.isnan(self.t_last_u) and math.isnan(self.dt):
            self.dt = t - self.t_last_u
        self.t_last_u = t
        o = self.osc if osc is None else osc
        ul = self.u_last if u_last is None else u_last
        choose(oscillation_kernel, u.shape[0])(t, np.ascontiguousarray(u, dtype=float), ul,
                                               self.a_max, float(self.settling_time.max()), o)

    t_last_u: float = math.nan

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

    def result(self, completed: NDArray[np.bool_] | None = None) -> dict[str, Any]:
        """The metrics as a JSON-ready dict (see module doc).

        ``completed`` (N,): the vehicles that flew the whole run (default all); settling is
        judged on those only (a vehicle lost before its settling time never had to settle)."""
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
                "saturated_fraction": (float(self.osc[1, i] / self.osc[0, i]) if self.osc[0, i] > 0
                                       else None),
                "nonfinite_commands": int(self.nonfinite[i]),
                "samples": int(self.vehicle_samples[i]),
                "min_separation": _num(self.sep.near[i]),
                "obstacles": [
                    {"obstacle": b + 1, "kind": KINDS[int(self.obstacle_kinds[b])],  # type: ignore[index]
                     "min_distance": _num(self.min_distance[i, b]),
                     "min_clearance": _num(self.min_distance[i, b] - self.radii[b]),
                     "radius": _num(self.radii[b]), "collision_samples": int(self.collisions[i, b]),
                     "avoidance_samples": int(self.active_samples[i, b])}
                    for b in range(m)
                ],
            })
        done = np.ones(n, dtype=bool) if completed is None else np.asarray(completed, dtype=bool)
        fe = self.final_error[done]
        settled = bool(done.any()) and bool(np.all(np.isfinite(fe)))
        final_ok = settled and bool(np.all(fe < self.rho_inf))
        violations = int(self.violations1.sum() + self.violations2.sum())
        collisions = int(self.collisions.sum())
        peak = float(self.peak_accel.max()) if n else 0.0
        sep = self.sep.result(self.vehicle_numbers)
        return {
            "samples": self.samples,
            "t_start": _num(self.t_first),
            "t_end": _num(self.t_last),
            "vehicles": vehicles,
            "violations": violations,
            "violations_position": int(self.violations1.sum()),
            "violations_velocity": int(self.violations2.sum()),
            "collisions": collisions,
            **sep,
            "avoidance_intervals": self.intervals,
            "max_xi1": _num(self.max_xi1.max()) if n else None,
            "max_xi2": _num(self.max_xi2.max()) if n else None,
            "peak_accel": _num(peak),
            "raw_peak_accel": _num(float(self.raw_peak.max()) if n else 0.0),
            **(osc := oscillation_summary(self.osc, self.dt)),
            "verdict": {
                "not_oscillating": (osc["saturated_fraction"] is None
                                    or osc["saturated_fraction"] <= SATURATION_LIMIT),
                "envelopes_held": violations == 0,
                "settled_within_rho_inf": final_ok,
                "settling_reached": settled,
                "collision_free": collisions == 0 and sep["vehicle_collisions"] == 0,
                "within_a_max": bool(peak <= self.a_max * (1 + 1e-9)) if math.isfinite(self.a_max) else True,
                "all_finite": int(self.nonfinite.sum()) == 0,
            },
        }


def separation_settings(mission: Any) -> dict[str, Any]:
    """The :class:`MetricsAccumulator` keywords a mission sets besides the law's arrays: the
    separation (its ``vehicles.radius``, ``.separation`` and ``.airborne_height``) and its
    obstacles' heights and kinds (every driver passes these, so cylinders are judged as such)."""
    v = mission.vehicles
    obs = mission.obstacles
    return {"vehicle_radius": v.radius, "separation": v.separation,
            "airborne_height": v.airborne_height, "obstacle_heights": obs.height,
            "obstacle_kinds": obs.kind}


class SeparationAccumulator:
    """Vehicle-vehicle distances over a run (:func:`~gcs_ptpf.core.separation.separation_kernel`).

    A pair is judged on a sample when both vehicles are judged and at or above
    ``airborne_height`` (vehicles standing on the ground before take-off are where the operator
    put them, not where the law flew them). Up to :data:`BRUTE_PAIRS` pairs the minimum is exact;
    above (N > 200) pairs farther than ``max(4 separation, 10 m)`` are not looked at, so a
    minimum above that is reported as None.
    """

    def __init__(self, n: int, radius: float, separation: float, airborne_height: float,
                 groups: NDArray[np.int64] | None = None) -> None:
        self.n = n
        self.radius = float(radius)
        self.separation = float(separation)
        self.groups = (np.zeros(n, dtype=np.int64) if groups is None
                       else np.ascontiguousarray(groups, dtype=np.int64))
        reach = math.inf if n * n <= BRUTE_PAIRS else max(4.0 * separation, 10.0)
        self.near = np.full(n, np.inf)
        # [min separation, its time, airborne height, separation, collision distance, reach,
        #  batch block]
        from gcs_ptpf.core.law import group_block

        self.f = np.array([np.inf, np.nan, airborne_height, separation, 2.0 * radius, reach,
                           float(group_block(self.groups))])
        self.i = np.array([-1, -1, 0, 0], dtype=np.int64)  # [row a, row b, violations, collisions]
        self._all = np.ones(n, dtype=np.bool_)

    def update(self, t: float, P: NDArray[np.float64], judged: NDArray[np.bool_] | None = None) -> None:
        jm = self._all if judged is None else np.ascontiguousarray(judged, dtype=np.bool_)
        choose(separation_kernel, self.n)(float(t), np.ascontiguousarray(P, dtype=float),
                                          self.groups, jm, self.near, self.f, self.i)

    def result(self, numbers: list[int] | None = None) -> dict[str, Any]:
        """``min_separation`` (m; None: no pair judged), ``min_separation_pair`` (vehicle
        numbers), ``min_separation_t``, ``separation_violations`` and ``vehicle_collisions``
        (samples x pairs below ``separation`` / below 2 radius), ``separation``, ``vehicle_radius``."""
        num = numbers if numbers is not None else list(range(1, self.n + 1))
        a, b = int(self.i[0]), int(self.i[1])
        seen = a >= 0
        return {
            "min_separation": _num(self.f[0]) if seen else None,
            "min_separation_pair": [num[a], num[b]] if seen else None,
            "min_separation_t": _num(self.f[1]) if seen else None,
            "separation_violations": int(self.i[2]),
            "vehicle_collisions": int(self.i[3]),
            "separation": self.separation,
            "vehicle_radius": self.radius,
            "airborne_height": _num(self.f[2]),
        }


def _num(x: float) -> float | None:
    x = float(x)
    return None if math.isnan(x) else (x if math.isfinite(x) else (1e308 if x > 0 else -1e308))


def _axes(a: NDArray[np.float64]) -> dict[str, float | None]:
    return {ax: _num(a[k]) for k, ax in enumerate(AXES)}


def write_metrics(metrics: dict[str, Any], path: str | Path) -> Path:
    """Write ``metrics`` as JSON, atomically (a temporary file renamed over ``path``): a
    reader, or a run killed meanwhile, never leaves half a file."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(p, json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    return p


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to a temporary file next to ``path``, fsync it, and rename it over ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
