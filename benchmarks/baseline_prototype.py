"""A plain prototype of the printed law: the baseline the product's law is timed against.

    .venv/bin/python benchmarks/baseline_prototype.py              # N = 1000, 10000, M = 2
    .venv/bin/python benchmarks/baseline_prototype.py --n 1000 --quick

What a careful first implementation would look like (issue 16, item 3): vectorised numpy,
scipy's sparse adjacency / Laplacian for the neighbour sums (or a dense matrix, ``dense=True``),
scipy's KD-tree for the vehicle pairs, no numba, no hand-made kernels. Per tick it computes

- the filters (12)-(13) with the stable bound estimator in place of (14) (docs/equations.md),
  integrated exactly as :mod:`gcs_ptpf.core.filters` does (messages of the interval start
  extrapolated to first order, linearly implicit Euler sub-steps, the tanh switch), with the
  in-neighbour sums ``A F`` as one sparse (or dense) matrix product, ``A = D_in - L``;
- the PTPF (16) and the barrier transforms (17) with the controller (15), (18), (19);
- the bounded obstacle repulsion on every vehicle x obstacle pair (no broad phase) and the
  vehicle-vehicle push (docs/separation.md) on the KD-tree's pairs, faded near the envelope;
- the saturation ``|u| <= a_max``, non-finite entries zeroed.

It computes the same command as :class:`gcs_ptpf.core.law.FormationLaw` (to rounding:
tests/core/test_baseline_prototype.py), so the ratio of their step times is a fair one. It
reads only the mission's parameters (graph edges, reference, envelopes, gains), never the
law's kernels. The printed avoidance form and the Monte Carlo groups are not prototyped.

:func:`scenario` is the placement benchmarks/bench_core.py times (chain graph, slots 4 m
apart, random states, M obstacles among the vehicles); :func:`time_step` times any step
function on it (median of 5 blocks after a settling run); :func:`time_prototype_step` is the
prototype's figure.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from gcs_ptpf.core.law import LawConfig, ObstacleField, Obstacles

ROOT = Path(__file__).resolve().parents[1]
XI_CLIP = 1.0 - 1e-9  # |xi| clipped before the log of (17)
GRAD_CAP = 3.0  # cap on a pair's gradient norm (the bounded repulsion)
SIDE_BLEND = 0.1  # weight of the step to the right in the vehicles' sidestep
VEHICLE_FADE = 0.8  # |xi| past which the vehicles' push fades to 0 at the envelope


def ptpf(t: float, rho0: NDArray, rho_inf: NDArray, l: NDArray, T: NDArray) -> NDArray:
    """(16): ``(T - t)/T (rho0 - rinf) exp(-l t) + rinf`` for t < T, ``rinf`` after."""
    frac = np.maximum(T - t, 0.0) / np.where(T > 0, T, 1.0)
    return frac * (rho0 - rho_inf) * np.exp(-l * t) + rho_inf


def barrier(xi: NDArray) -> NDArray:
    """(17): ``ln((1 + xi) / (1 - xi))``, xi clipped inside (-1, 1)."""
    x = np.clip(xi, -XI_CLIP, XI_CLIP)
    return np.log((1.0 + x) / (1.0 - x))


def clamp_norm(u: NDArray, limit: float) -> NDArray:
    """Rows of norm > limit scaled down to it."""
    if not np.isfinite(limit):
        return u
    n = np.linalg.norm(u, axis=1)
    return u * np.minimum(1.0, limit / np.maximum(n, 1e-300))[:, None]


def predict(rel: NDArray, vrel: NDArray, radius: NDArray | float, reach: float, a_brake: float,
            horizon: float, eps: float) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Prediction (4)-(8), corrected, for K pairs, and the clearance's gradient (29) + (30):
    ``(gradient (K, 3), active (K,), miss vector (K, 3), n (K, 3), clearance (K,))``;
    ``reach`` is dis_saf (obstacles) or the vehicles' margin."""
    d = np.linalg.norm(rel, axis=1)
    n = rel / np.maximum(d, 1e-12)[:, None]
    closing = np.einsum("kd,kd->k", vrel, n)  # (4)
    v2 = np.einsum("kd,kd->k", vrel, vrel)
    moving = v2 > eps
    dt = np.where(moving, -np.einsum("kd,kd->k", rel, vrel) / np.where(moving, v2, 1.0), 0.0)
    dt = np.clip(dt, 0.0, horizon)  # (5)
    miss = rel + vrel * dt[:, None]
    threat = np.linalg.norm(miss, axis=1) <= radius + reach  # (6), (7)
    approach = np.maximum(-closing, 0.0)
    clearance = d - radius - approach**2 / (2.0 * a_brake)  # (8), the physical sign
    on = threat & (clearance <= reach)
    c = approach / a_brake
    grad = n + c[:, None] * (vrel - closing[:, None] * n) / np.maximum(d, 1e-12)[:, None] \
        + c[:, None] * n  # (29) + (30), corrected
    return grad, on, miss, n, clearance


class PrototypeLaw:
    """The prototype: :meth:`start`, then :meth:`step` per tick, like FormationLaw."""

    def __init__(self, cfg: LawConfig, dense: bool = False) -> None:
        if cfg.groups is not None:
            raise ValueError("the prototype flies one group")
        if cfg.avoidance is not None and cfg.avoidance.form != "bounded":
            raise ValueError("the prototype has the bounded avoidance form only")
        self.cfg = cfg
        g = cfg.graph
        n = g.count
        A = sp.csr_matrix((g.weights, (g.receivers, g.senders)), shape=(n, n))
        deg = np.asarray(A.sum(axis=1)).ravel()
        self.L = sp.diags(deg) - A  # the Laplacian of the paper's graph theory
        # The neighbour sums sum_j a_ij x_j are the off-diagonal part of L, with the sign flipped.
        self.A = A.toarray() if dense else A.tocsr()
        self.b = g.pinning[:, None].astype(float)
        self.D = deg[:, None] + self.b
        self.F = np.zeros((4, n, 3))
        self.t_filter = 0.0

    def start(self, t0: float = 0.0) -> None:
        ref = self.cfg.reference
        self.F[0] = ref.position(t0)
        self.F[1] = ref.velocity(t0)
        F1, F2 = ref.bounds
        self.F[2] = F1
        self.F[3] = F2
        if self.cfg.filter_initial == "zero":
            self.F[:] = 0.0
        self.t_filter = t0

    def advance(self, t: float) -> None:
        """(12), (13) and the bound estimator over [t_filter, t]."""
        dt = t - self.t_filter
        if dt <= 0:
            return
        p, ref = self.cfg.filter, self.cfg.reference
        k = max(1, int(np.ceil(dt / p.max_substep - 1e-9)))
        h = dt / k
        ts = self.t_filter + h * np.arange(1, k + 1)
        Pd, dPd = ref.position(ts), ref.velocity(ts)
        F, D, b = self.F, self.D, self.b
        n = F.shape[1]
        # one product for all four states and three axes: (N, N) @ (N, 12)
        nb = (self.A @ F.transpose(1, 0, 2).reshape(n, 12)).reshape(n, 4, 3).transpose(1, 0, 2)
        c0, c1, c2, inv_w = p.c0, p.c1, p.c2, 1.0 / p.width
        q1, q2 = F[0].copy(), F[1].copy()
        c0F = c0 * (F[2] + F[3])
        a0, a1 = 1.0 + h * c0, h * h * c2 + h * c1
        for j in range(k):
            z1 = D * q1 - nb[0] - ((j + 1) * h) * nb[1] - b * Pd[j]
            z2 = D * q2 - nb[1] - b * dPd[j]
            s = c2 * z1 + c1 * z2
            if p.switch == "tanh":
                th = np.tanh(s * inv_w)
                f0 = -(s + c0 * q2 + c0F * th)
                DG = D * (1.0 + c0F * inv_w * (1.0 - th * th))
            else:
                f0 = -(s + c0 * q2 + c0F * np.sign(s))
                DG = D * np.ones_like(s)
            q2 = q2 + h * (f0 - h * c2 * DG * q2) / (a0 + a1 * DG)  # linearly implicit Euler
            q1 = q1 + h * q2
        decay = np.exp(-(p.estimator_gain * h * k) * D)
        for r, Fp in ((2, ref.bounds[0]), (3, ref.bounds[1])):
            target = (nb[r] + b * Fp) / D
            F[r] = target + (F[r] - target) * decay
        F[0], F[1] = q1, q2
        self.t_filter = t

    def step(self, t: float, P: NDArray, Q: NDArray, obstacles: Obstacles | None = None) -> NDArray:
        """The saturated command (N, 3) at ``t`` for mission-frame states P, Q (N, 3)."""
        cfg, c = self.cfg, self.cfg.controller
        self.advance(t)
        q1, q2 = self.F[0], self.F[1]
        e1 = P - q1 - cfg.delta  # (15)
        pe, ve = cfg.position_envelope, cfg.velocity_envelope
        xi1 = e1 / ptpf(t, pe.rho0, pe.rho_inf, pe.l, pe.settling_time)  # (16), (17)
        v = -c.K1 * barrier(xi1)  # (18)
        if c.feedforward:
            v = v + q2
        v = clamp_norm(v, c.v_max)
        e2 = Q - v - cfg.gamma
        xi2 = e2 / ptpf(t, ve.rho0, ve.rho_inf, ve.l, ve.settling_time)
        u = -c.K2 * barrier(xi2)  # (19) without avoidance
        av = cfg.avoidance
        if av is not None and obstacles is not None and obstacles.count:
            u = u + self.obstacle_push(P, Q, obstacles)
        if av is not None and av.vehicles:
            xi = np.maximum(np.abs(xi1), np.abs(xi2))
            fade = np.clip((1.0 - xi) / (1.0 - VEHICLE_FADE), 0.0, 1.0)
            u = u + self.vehicle_push(P, Q) * np.where(np.isfinite(fade), fade, 0.0)
        bad = ~np.isfinite(u)
        u = np.where(bad, 0.0, u)
        norm = np.linalg.norm(u, axis=1)
        return u * np.where(norm > c.a_max, c.a_max / np.maximum(norm, 1e-300), 1.0)[:, None]

    def obstacle_push(self, P: NDArray, Q: NDArray, obs: Obstacles) -> NDArray:
        """The bounded repulsion summed over every vehicle x obstacle pair."""
        av = self.cfg.avoidance
        assert av is not None
        n, m = P.shape[0], obs.count
        rel = (P[:, None, :] - obs.position[None]).reshape(-1, 3)
        vrel = (Q[:, None, :] - obs.velocity[None]).reshape(-1, 3)
        rad = np.broadcast_to(obs.radius, (n, m)).ravel()
        grad, on, _miss, _n, clearance = predict(rel, vrel, rad, av.dis_saf, av.a_brake,
                                                 av.horizon, av.rel_speed_eps)
        grad = grad * np.minimum(1.0, GRAD_CAP / np.maximum(np.linalg.norm(grad, axis=1), 1e-12))[:, None]
        mag = np.where(on, 1.0 / np.maximum(clearance, av.min_clearance) - 1.0 / av.dis_saf, 0.0)
        return (grad * mag[:, None] * av.K3).reshape(n, m, 3).sum(axis=1)

    def vehicle_push(self, P: NDArray, Q: NDArray) -> NDArray:
        """The vehicles' push (docs/separation.md) over the KD-tree's pairs within reach."""
        av = self.cfg.avoidance
        assert av is not None
        n = P.shape[0]
        u = np.zeros((n, 3))
        speed = np.linalg.norm(Q, axis=1)
        speed = np.where(np.isfinite(speed), speed, 0.0)
        vr = speed + speed.max()
        reach = av.separation + av.vehicle_margin + vr * vr / (2.0 * av.a_brake)
        ok = np.all(np.isfinite(P), axis=1)
        idx = np.nonzero(ok)[0]
        pairs = cKDTree(P[idx]).query_pairs(float(reach.max()), output_type="ndarray")
        if pairs.size == 0:
            return u
        i = np.concatenate([idx[pairs[:, 0]], idx[pairs[:, 1]]])
        j = np.concatenate([idx[pairs[:, 1]], idx[pairs[:, 0]]])
        rel = P[i] - P[j]
        keep = np.linalg.norm(rel, axis=1) <= reach[i]
        i, j, rel = i[keep], j[keep], rel[keep]
        vrel = Q[i] - Q[j]
        grad, on, miss, nrm, clearance = predict(rel, vrel, av.separation, av.vehicle_margin,
                                                 av.a_brake, av.horizon, av.rel_speed_eps)
        # sidestep across the line of sight, towards the predicted miss plus the slots' offset,
        # blended with a step to the vehicle's right (e_z x n; e_x x n when stacked)
        s = miss + self.cfg.delta[i] - self.cfg.delta[j]
        s = s - np.einsum("kd,kd->k", s, nrm)[:, None] * nrm
        right = np.stack([-nrm[:, 1], nrm[:, 0], np.zeros(len(i))], axis=1)
        flat = np.hypot(right[:, 0], right[:, 1]) < 1e-6
        right[flat] = np.stack([np.zeros(flat.sum()), -nrm[flat, 2], nrm[flat, 1]], axis=1)
        s = s + SIDE_BLEND * right / np.maximum(np.linalg.norm(right, axis=1), 1e-12)[:, None]
        grad = grad + av.vehicle_lateral * s / np.maximum(np.linalg.norm(s, axis=1), 1e-12)[:, None]
        grad = grad * np.minimum(1.0, GRAD_CAP / np.maximum(np.linalg.norm(grad, axis=1), 1e-12))[:, None]
        mag = np.where(on, 1.0 / np.maximum(clearance, av.min_clearance) - 1.0 / av.vehicle_margin, 0.0)
        contrib = grad * mag[:, None] * av.K3
        for a in range(3):
            u[:, a] = np.bincount(i, weights=contrib[:, a], minlength=n)
        return clamp_norm(u, av.vehicle_cap)


def scenario(n: int, m: int = 2, vehicles: bool = True) -> tuple[LawConfig, NDArray, NDArray, ObstacleField]:
    """benchmarks/bench_core.py's placement: paper_flight's law on a chain of ``n`` vehicles with
    slots 4 m apart, states uniform around the slots, ``m`` obstacles among the vehicles."""
    from gcs_ptpf.core.topology import Graph
    from gcs_ptpf.mission import load_mission

    base = load_mission(ROOT / "mission_configs" / "paper_flight.toml").law
    cfg = replace(base, graph=Graph.chain(n),
                  delta=np.arange(1, n + 1)[:, None] * np.array([4.0, 0, 0]),
                  gamma=np.tile([0.0, 1.0, 0.0], (n, 1)))
    if not vehicles:
        assert cfg.avoidance is not None
        cfg = replace(cfg, avoidance=replace(cfg.avoidance, vehicles=False))
    rng = np.random.default_rng(n * 100 + m)
    P = cfg.delta + rng.uniform(0, 5, (n, 3)) + np.array([0, 0, 3.0])
    Q = rng.normal(0, 1, (n, 3))
    idx = rng.integers(0, n, m)
    field = ObstacleField(P[idx] + rng.normal(0, 1.0, (m, 3)), rng.normal(0, 1, (m, 3)), np.full(m, 0.3))
    return cfg, P, Q, field


def time_step(step: Callable[[float, NDArray, NDArray, Obstacles], object], P: NDArray, Q: NDArray,
              field: ObstacleField, quick: bool = False, settle: int = 1000) -> dict[str, float]:
    """Microseconds per call of ``step(t, P, Q, obstacles)`` at 50 Hz ticks: the median (and
    min, max) of 5 blocks after a warm-up call and ``settle`` ticks (bench_core's protocol: one
    machine freeze spoils one block, not the median)."""
    n = P.shape[0]
    h = 0.02
    step(0.0, P, Q, field.at(0.0))  # warm-up (compilation, for a compiled step)
    reps = max(20, int((5e4 if quick else 2e5) / n))
    start = reps + 1 if quick else max(reps + 1, settle)
    for k in range(1, start):
        step(k * h, P, Q, field.at(k * h))
    blocks = []
    for b in range(5):
        t0 = time.perf_counter()
        for k in range(start + b * reps, start + (b + 1) * reps):
            step(k * h, P, Q, field.at(k * h))
        blocks.append((time.perf_counter() - t0) / reps * 1e6)
    return {"median": float(np.median(blocks)), "min": min(blocks), "max": max(blocks)}


def time_prototype_step(n: int, m: int = 2, dense: bool = False, vehicles: bool = True,
                        quick: bool = False) -> float:
    """The prototype's microseconds per step at ``n`` vehicles, ``m`` obstacles (median of 5
    blocks, :func:`time_step` on :func:`scenario`). The function benchmarks/bench_core.py calls
    for the ratio to :class:`~gcs_ptpf.core.law.FormationLaw` in the same run."""
    cfg, P, Q, field = scenario(n, m, vehicles)
    proto = PrototypeLaw(cfg, dense=dense)
    proto.start(0.0)
    return time_step(proto.step, P, Q, field, quick)["median"]


def time_law_step(n: int, m: int = 2, vehicles: bool = True, quick: bool = False) -> float:
    """:class:`~gcs_ptpf.core.law.FormationLaw`'s step on the same scenario and protocol."""
    from gcs_ptpf.core.law import FormationLaw

    cfg, P, Q, field = scenario(n, m, vehicles)
    law = FormationLaw(cfg)
    law.start(0.0)
    return time_step(law.step, P, Q, field, quick)["median"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--m", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, no settling run")
    args = ap.parse_args()
    from gcs_ptpf.core.jit import backend

    print(f"| N (M = {args.m}) | prototype sparse (us) | prototype dense (us) | FormationLaw (us) "
          "| law / sparse | law / dense |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n in args.n:
        sparse = time_prototype_step(n, args.m, quick=args.quick)
        dense = time_prototype_step(n, args.m, dense=True, quick=args.quick) if n <= 2000 else float("nan")
        law = time_law_step(n, args.m, quick=args.quick)
        print(f"| {n} | {sparse:.0f} | {dense:.0f} | {law:.0f} ({backend(n)}) | "
              f"{sparse / law:.2f}x faster | {dense / law:.2f}x faster |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
