"""Offline closed-loop simulation: the control law at the mission's rate over 1 kHz physics.

Each control tick evaluates :class:`~gcs_ptpf.core.law.FormationLaw` on the true states and
holds its command (zero-order hold) over ``physics_rate / control_rate`` physics steps, which
:meth:`~gcs_ptpf.plant.Plant.hold` integrates in closed form (disturbance sampled at every
physics step). The same law object and the same plant serve the live loop's mock vehicles.

``simulate_batch`` runs K independent copies of the mission (random starts from the mission's
spawn box, one seed each) as one swarm of K x N vehicles with a block-diagonal graph: the
paper's Fig. 7 "various initial conditions", vectorised.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.filters import substep_count
from gcs_ptpf.core.jit import ENABLED, backend, choose, fast
from gcs_ptpf.core.law import FormationLaw, LawConfig
from gcs_ptpf.core.setpoint import predictor_length, predictor_weights
from gcs_ptpf.disturbance import Disturbance, PaperDisturbance
from gcs_ptpf.errors import MissionError
from gcs_ptpf.metrics import MetricsAccumulator, separation_settings
from gcs_ptpf.mission import Mission, assign_slots, random_spawn
from gcs_ptpf.plant import Plant, ResponsePlant
from gcs_ptpf.response import SETPOINT_MODES, ResponseModel
from gcs_ptpf.sim.engine import run_ticks
from gcs_ptpf.sim.losses import LossSchedule, VehicleLoss
from gcs_ptpf.trajectory import Trajectory

Progress = Callable[[float, float], None]  # (simulated time, total)


@dataclass
class SimulationResult:
    metrics: dict[str, Any]
    trajectory: Trajectory | None
    wall_seconds: float  # the ticks alone: what the rate ("x real time") is computed from
    simulated_seconds: float
    #: the first call of the tick kernel, on no ticks: numba's cache load (or compilation)
    first_call_seconds: float = 0.0
    #: from the start of the run to that first call: the law, the plant, the accumulators
    setup_seconds: float = 0.0

    @property
    def realtime_factor(self) -> float:
        return self.simulated_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf


def law_config_for(mission: Mission, *, avoidance: bool | None = None, ablation: bool = False) -> LawConfig:
    """The mission's law, optionally without avoidance or with constant envelopes (Fig. 8)."""
    cfg = mission.law
    if avoidance is False:
        cfg = replace(cfg, avoidance=None)
    elif avoidance is True and cfg.avoidance is None:
        raise MissionError(f"{mission.source}: avoidance: disabled in the mission, cannot force it on")
    if ablation:
        cfg = replace(
            cfg,
            position_envelope=Envelope.constant(cfg.position_envelope.rho0),
            velocity_envelope=Envelope.constant(cfg.velocity_envelope.rho0),
        )
    return cfg


def simulate(
    mission: Mission,
    *,
    avoidance: bool | None = None,
    ablation: bool = False,
    duration: float | None = None,
    spawn: NDArray[np.float64] | None = None,
    record: bool = True,
    record_rate: float = 100.0,
    progress: Progress | None = None,
    lose: Sequence[VehicleLoss] = (),
    repair: bool = True,
) -> SimulationResult:
    """Integrate the closed loop of ``mission``; returns metrics and (optionally) the record.

    ``lose``: vehicles lost during the run, the graph repaired (``repair=False``: not repaired,
    a negative control), :mod:`gcs_ptpf.sim.losses`."""
    cfg = law_config_for(mission, avoidance=avoidance, ablation=ablation)
    P0 = mission.vehicles.spawn if spawn is None else np.asarray(spawn, dtype=float)
    mission.validate_initial_errors(P0)
    losses = LossSchedule(lose, cfg.graph, mission.control_rate, repair) if lose else None
    return _run(mission, cfg, P0, mission.make_disturbance(), duration, record, record_rate,
                progress, [v.number for v in mission.vehicles.specs], losses=losses)


def _judge(mission: Mission) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    # Final errors are judged after the mission's own settling times against its own rho_inf,
    # also for the ablation (whose constant envelopes have neither).
    pe = mission.law.position_envelope
    return pe.rho_inf, pe.settling_time


def _run(
    mission: Mission,
    cfg: LawConfig,
    P0: NDArray[np.float64],
    disturbance: Any,
    duration: float | None,
    record: bool,
    record_rate: float,
    progress: Progress | None,
    numbers: list[int],
    track_intervals: bool = True,
    losses: LossSchedule | None = None,
) -> SimulationResult:
    entered = time.perf_counter()
    n = P0.shape[0]
    T = mission.duration if duration is None else duration
    hc = 1.0 / mission.control_rate
    nsub = mission.control_substeps
    hp = hc / nsub
    steps = math.floor(T * mission.control_rate + 1e-9) + 1
    plant = Plant(P0, None, mission.vehicles.plant, disturbance)
    law = FormationLaw(cfg)
    law.start(0.0)
    la = law.arrays
    obstacles = mission.obstacles
    m = obstacles.count
    rho_inf, settle_T = _judge(mission)
    acc = MetricsAccumulator(
        cfg.delta, cfg.gamma, rho_inf, settle_T, obstacles.radius, a_max=cfg.controller.a_max,
        track_intervals=track_intervals, vehicle_numbers=numbers,
        **separation_settings(mission), groups=la.groups,
    )
    vsep = (la.ids, la.groups, la.vc_for(n, True), np.ones(n, dtype=np.bool_), acc.sep.near,
            acc.sep.f, acc.sep.i)
    every = max(1, round(mission.control_rate / record_rate)) if record else 0
    n_rec = (steps - 1) // every + 1 if record else 0
    rec = (np.zeros(n_rec), np.zeros((n_rec, 8, n, 3)), np.zeros((n_rec, 3, 3)),
           np.zeros((n_rec, m, 3)), np.zeros((n_rec, n, m), dtype=np.bool_))
    nf = substep_count(hc, cfg.filter)
    hf = hc / nf
    delay = mission.delay_steps
    pending = np.zeros((delay, 3, n, 3))
    head = np.zeros(1, dtype=np.int64)
    p = mission.vehicles.plant
    has_d = disturbance is not None and disturbance.bound.any()
    plant_c = np.array([hc, hp, nsub, p.lag, p.a_max, 1.0 if p.ground else 0.0,
                        1.0 if has_d else 0.0, steps - 1])
    law_arrays = (law.state.data, la.idx, la.w, la.D, la.b, la.Fb, la.fc, la.delta, la.gamma,  # type: ignore[union-attr]
                  la.K1, la.K2, la.K3, la.active)
    law_c = np.concatenate([[hf, la.v_max, 1.0 if la.feedforward else 0.0, la.a_max,
                             la.avoid_form, la.a_printed], la.ac])
    wP, wQ = plant.disturbance_weights(hp, nsub)
    settle = np.ascontiguousarray(settle_T, dtype=float)
    no_ref = np.zeros((0, 2, 3))
    # every kind in one struct of arrays; run_ticks puts each tick's positions in
    obstacle_arrays = obstacles.arrays_at(obstacles.position0)
    hist_on = track_intervals and m > 0
    # Chunks bound the memory of the time tables (the disturbance table dominates).
    resp, resp_c = response_arrays(mission, P0, hc, hp, acc, float(settle_T.max()), cfg.controller.a_max)
    # A response plant steps every physics step with a dozen small arrays per step: compiled at
    # any size (6000 vehicles: 2.5x faster than numpy here), the closed-form plant as chosen by N.
    compiled_plant = ENABLED and resp_c[0] > 0.5
    ticks_kernel = fast(run_ticks) if compiled_plant else choose(run_ticks, n)
    acc.dt = hc
    chunk = max(1, min(steps, 2_000_000 // max(1, nsub * n * 3), 4096))

    def call(k0: int, k1: int, tables: tuple, hist: NDArray, d_sub: NDArray) -> None:
        accs = (acc.max_xi1, acc.max_xi2, acc.violations1, acc.violations2, acc.final_error,
                acc.min_distance, acc.collisions, acc.peak_accel, acc.saturated, acc.nonfinite,
                acc.active_samples, hist, acc.raw_peak)
        ticks_kernel(k0, k1, every, (plant.P, plant.Q, plant.A, pending, head, d_sub), plant_c,
                     law_arrays, law_c, tables, accs, rec, resp, resp_c, vsep)

    def chunk_inputs(k0: int, k1: int) -> tuple[NDArray, tuple, NDArray, NDArray]:
        """The time tables of ticks k0 .. k1 - 1, the activity history and the disturbance."""
        ts = hc * np.arange(k0, k1)
        sub_t = ((ts - hc)[:, None] + hf * np.arange(1, nf + 1)).ravel()  # sub-step ends in (t_(k-1), t_k]
        ref_tab = np.empty((k1 - k0, nf, 2, 3))
        ref_tab[:, :, 0] = cfg.reference.position(sub_t).reshape(-1, nf, 3)
        ref_tab[:, :, 1] = cfg.reference.velocity(sub_t).reshape(-1, nf, 3)
        d_sub = (np.ascontiguousarray(
            disturbance((ts[:, None] + hp * np.arange(nsub)).ravel()).reshape(k1 - k0, nsub, n, 3))
            if has_d else np.zeros((0, nsub, n, 3)))
        tables = (ts, ref_tab, cfg.position_envelope.rho(ts), cfg.velocity_envelope.rho(ts),
                  cfg.reference.position(ts), np.ascontiguousarray(obstacles.positions(ts)),
                  obstacle_arrays, settle, wP, wQ, no_ref)
        hist = np.zeros((k1 - k0 if hist_on else 0, n, m), dtype=np.bool_)
        return ts, tables, hist, d_sub

    # Start-up apart from the rate: one call on no ticks (k0 = k1: no effect; the same argument
    # types as every chunk's) loads the compiled kernel from numba's cache (compiles it when the
    # cache is cold) before the clock of the rate starts.
    first0 = time.perf_counter()
    call(0, 0, *chunk_inputs(0, 0)[1:])
    first_call = time.perf_counter() - first0
    setup = first0 - entered
    wall0 = time.perf_counter()
    sched = losses or LossSchedule((), cfg.graph, mission.control_rate)
    for k0, k1 in sched.chunks(steps, chunk):
        if sched.apply(k0, law, acc, vsep[3], resp[5]):  # a vehicle lost: the repaired graph
            law_arrays = (*law_arrays[:1], la.idx, la.w, la.D, la.b, *law_arrays[5:12], la.active)
        ts, tables, hist, d_sub = chunk_inputs(k0, k1)
        call(k0, k1, tables, hist, d_sub)
        if hist_on:
            acc.fold_activity(ts, hist)
        if progress is not None:
            progress(min(float(ts[-1]), T), T)
    acc.samples, acc.t_first, acc.t_last = steps, 0.0, hc * (steps - 1)
    wall = time.perf_counter() - wall0
    traj = None
    if record:
        vec = rec[1]
        traj = Trajectory(
            t=rec[0], P=vec[:, 0], Q=vec[:, 1], u=vec[:, 2], q1=vec[:, 3], v=vec[:, 4],
            xi1=vec[:, 5], xi2=vec[:, 6], u_avoid=vec[:, 7], rho1=rec[2][:, 0], rho2=rec[2][:, 1],
            P_d=rec[2][:, 2], obstacles=rec[3], avoid_active=rec[4], delta=cfg.delta,
            radii=obstacles.radius, dis_saf=cfg.avoidance.dis_saf if cfg.avoidance else 0.0,
            settling_time=settle_T, vehicle_numbers=numbers, obstacle_heights=obstacles.height,
        )
    if sched:
        metrics = acc.result(sched.finish(acc, steps))
        sched.report(metrics)
    else:
        metrics = acc.result()
    metrics["mission"] = mission.name
    metrics["control_rate"] = mission.control_rate
    metrics["physics_rate"] = mission.physics_rate
    metrics["delay_steps"] = delay
    metrics["backend"] = backend() if compiled_plant else backend(n)
    metrics["wall_seconds"] = wall
    metrics["realtime_factor"] = (T / wall) if wall > 0 else None
    metrics["first_call_seconds"] = first_call
    metrics["setup_seconds"] = setup
    return SimulationResult(metrics, traj, wall, T, first_call, setup)


def response_arrays(mission: Mission, P0: NDArray[np.float64], hc: float, hp: float,
                    acc: MetricsAccumulator, t_settle: float, a_law: float,
                    ) -> tuple[Any, NDArray[np.float64]]:
    """The response plant's and the setpoint generator's arrays for :func:`run_ticks`.
    (The first is the 19-tuple ``run_ticks`` declares, typed there: gcs_ptpf/sim/engine.py.)

    Vehicles start at rest at ``P0``; the reference (reference modes) starts on them.
    """
    n = P0.shape[0]
    fl = mission.flight
    models = mission_responses(mission, n)
    mode = SETPOINT_MODES.index(fl.setpoint)
    if models is not None:
        rp = ResponsePlant(P0, models, hp, mission.vehicles.plant.a_max, mission.vehicles.plant.ground)
        S, H, rhead, Iv, C, Dm, lim, spool = rp.S, rp.H, rp.head, rp.I, rp.C, rp.Dm, rp.lim, rp.spool
        tau = np.stack([m.effective_delay() for m in models])
    else:
        S, H, rhead, Iv = np.zeros((n, 3)), np.zeros((1, n, 3)), np.zeros(1, dtype=np.int64), np.zeros((n, 3))
        C, Dm, lim, spool = np.zeros((6, n, 3)), np.zeros(n * 3, dtype=np.int64), np.zeros((2, n)), 0.0
        tau = np.full((n, 3), mission.vehicles.plant.lag + mission.delay_steps * hc)
    predict = fl.predict and bool(tau.any())
    length = predictor_length(tau, hc) if predict else 0
    wP, wQ = predictor_weights(tau, hc, length)
    resp = (S, H, rhead, Iv, P0.copy(), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((length, n, 3)),
            wP, wQ, np.ascontiguousarray(tau), C, Dm, lim, np.zeros((n, 3)), np.zeros((n, 3)),
            np.zeros((3, n, 3)), acc.osc, acc.u_last)
    resp_c = np.array([1.0 if models is not None else 0.0, float(mode), 1.0 if predict else 0.0,
                       fl.leash_m, fl.leash_m_s, fl.jerk_max * hc, spool, t_settle, a_law])
    return resp, resp_c


def mission_responses(mission: Mission, n: int) -> list[ResponseModel] | None:
    """Per vehicle response models for ``n`` simulated vehicles (a batch repeats the mission's)."""
    r = mission.vehicles.response
    if r is None:
        return None
    return [r[i % len(r)] for i in range(n)]


def simulate_batch(
    mission: Mission,
    seeds: int,
    *,
    seed_base: int = 0,
    avoidance: bool | None = None,
    duration: float | None = None,
    progress: Progress | None = None,
) -> SimulationResult:
    """K random starts of ``mission`` in one vectorised run (block-diagonal graph)."""
    if seeds < 1:
        raise ValueError("seeds must be >= 1")
    box = mission.vehicles.spawn_box
    if box is None:
        raise MissionError(
            f"{mission.source}: vehicles.spawn: --seeds needs a random spawn box "
            "(spawn = {{ kind = \"random\", low = [...], high = [...] }})"
        )
    n = mission.vehicles.count
    cfg = law_config_for(mission, avoidance=avoidance)
    slots = cfg.reference.position(0.0) + cfg.delta

    def start(seed: int) -> NDArray[np.float64]:
        pos = random_spawn(box[0], box[1], n, seed, box[2])
        return assign_slots(pos, slots) if box[3] == "nearest" else pos

    starts = np.concatenate([start(seed_base + s) for s in range(seeds)], axis=0)
    # Widening is not allowed: every start must meet |e(0)| < rho0 like a single run.
    e0 = starts - (cfg.reference.position(0.0) if cfg.filter_initial == "reference" else 0.0) \
        - np.tile(cfg.delta, (seeds, 1))
    if np.any(np.abs(e0) >= cfg.position_envelope.rho0):
        raise MissionError(f"{mission.source}: vehicles.spawn: some random starts violate |e(0)| < rho0")
    big = replace(
        cfg,
        graph=cfg.graph.replicate(seeds),
        delta=np.tile(cfg.delta, (seeds, 1)),
        gamma=np.tile(cfg.gamma, (seeds, 1)),
        groups=np.repeat(np.arange(seeds, dtype=np.int64), n),  # the copies never meet
    )
    dist = mission.disturbance
    disturbance: Disturbance
    if dist.kind == "paper":
        disturbance = PaperDisturbance(n * seeds, indices=np.tile(np.arange(1, n + 1.0), seeds),
                                       **dist.params)
    else:
        disturbance = dist.build(n * seeds)
    numbers = list(range(1, n * seeds + 1))
    res = _run(mission, big, starts, disturbance, duration, False, 0.0, progress, numbers,
               track_intervals=False)
    res.metrics = _batch_summary(res.metrics, seeds, n, seed_base)
    res.metrics["mission"] = mission.name
    return res


def _batch_summary(m: dict[str, Any], seeds: int, n: int, seed_base: int) -> dict[str, Any]:
    """Reduce K x N per-vehicle metrics to per-seed worst values and their distribution."""
    with warnings.catch_warnings():  # a run shorter than the settling times has all-NaN finals
        warnings.simplefilter("ignore", RuntimeWarning)
        return _batch_summary_nan(m, seeds, n, seed_base)


def _batch_summary_nan(m: dict[str, Any], seeds: int, n: int, seed_base: int) -> dict[str, Any]:
    veh = m["vehicles"]

    def worst(key: str) -> NDArray[np.float64]:
        a = np.array([[np.nan if v[key][ax] is None else v[key][ax] for ax in "xyz"] for v in veh])
        return a.reshape(seeds, n, 3)

    xi1, xi2, fin = worst("max_xi1"), worst("max_xi2"), worst("final_error")
    rinf = np.array([veh[0]["rho_inf"][ax] for ax in "xyz"])
    per_seed = {
        "max_xi1": np.nanmax(xi1, axis=(1, 2)),
        "max_xi2": np.nanmax(xi2, axis=(1, 2)),
        "final_error_over_rho_inf": np.nanmax(fin / rinf, axis=(1, 2)),
    }
    min_d = np.array([[o["min_distance"] - o["radius"] for o in v["obstacles"]] or [np.inf]
                      for v in veh]).reshape(seeds, n, -1).min(axis=(1, 2))
    min_sep = np.array([np.inf if v["min_separation"] is None else v["min_separation"]
                        for v in veh]).reshape(seeds, n).min(axis=1)
    min_sep = np.where(min_sep >= 1e308, np.inf, min_sep)
    sep, coll = m["separation"], 2.0 * m["vehicle_radius"]

    def dist(a: NDArray) -> dict[str, float]:
        q = np.nanpercentile(a, [0, 50, 90, 99, 100])
        return {"min": q[0], "p50": q[1], "p90": q[2], "p99": q[3], "max": q[4], "mean": float(np.nanmean(a))}

    return {
        "seeds": seeds,
        "seed_base": seed_base,
        "vehicles_per_seed": n,
        "distribution": {k: dist(v) for k, v in per_seed.items()}
        | {"min_clearance_to_radius": dist(min_d), "min_separation": dist(min_sep)},
        "runs_with_violations": int(np.sum((per_seed["max_xi1"] >= 1) | (per_seed["max_xi2"] >= 1))),
        "runs_not_settled": int(np.sum(~(per_seed["final_error_over_rho_inf"] < 1))),
        "runs_with_collisions": int(np.sum((min_d < 0) | (min_sep < coll))),
        "runs_with_separation_violations": int(np.sum(min_sep < sep)),
        "separation": sep,
        "separation_violations": m["separation_violations"],
        "vehicle_collisions": m["vehicle_collisions"],
        "violations": m["violations"],
        "collisions": m["collisions"],
        "peak_accel": m["peak_accel"],
        "wall_seconds": m["wall_seconds"],
        "verdict": m["verdict"],
    }
