"""What a flight leaves behind: its metrics and trajectories, the replay sidecar, its exit status.

:func:`run_result` folds the judged metrics (telemetry and, against mock vehicles, ground truth)
with the loop's own record (vehicles out, link counters, timings, graph repairs) into a
:class:`RunResult`; :func:`exit_code` is ``gcs-ptpf run``'s status; :func:`write_sidecar` writes
what a replay needs beyond the .tlog, atomically.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.core.law import LawOutput, Obstacles
from gcs_ptpf.metrics import MetricsAccumulator, atomic_write_text, separation_settings
from gcs_ptpf.mission import Mission
from gcs_ptpf.trajectory import Trajectory, TrajectoryRecorder

if TYPE_CHECKING:
    from gcs_ptpf.live.runner import LiveRunner


@dataclass
class RunResult:
    metrics: dict[str, Any]
    metrics_truth: dict[str, Any] | None
    trajectory: Trajectory | None
    truth_trajectory: Trajectory | None
    events: list[dict[str, Any]]
    ticks: int
    missed_ticks: int
    tlog_path: Path | None
    tick_stats: dict[str, Any] = field(default_factory=dict)


#: ``gcs-ptpf run``'s exit status (README, "What it does on every fault")
EXIT_OK = 0  # mission complete, every vehicle in the loop to the end
EXIT_STARTUP = 2  # refused to start (bad input, no heartbeat, handshake refused ...)
EXIT_VEHICLES_LOST = 3  # flown to its end, some vehicles lost on the way
EXIT_ALL_OUT = 4  # every vehicle left the loop: the flight ended there
EXIT_INTERRUPTED = 130  # stopped by the operator before the end (Ctrl-C, a stop event): 128 + SIGINT
EXIT_TERMINATED = 143  # stopped by SIGTERM before the end: 128 + SIGTERM


def exit_code(stop_reason: str | None, completed: int, count: int) -> int:
    """The exit status of a flight that ran: 0 only for a completed mission with every vehicle
    to the end; 4 all vehicles out; 130 / 143 stopped by the operator (Ctrl-C or a stop event /
    SIGTERM: after the same clean stop, but the mission was not completed); 3 completed with some
    vehicles lost."""
    if stop_reason == "all vehicles out" or (count and completed == 0):
        return EXIT_ALL_OUT
    if stop_reason == "signal SIGTERM":
        return EXIT_TERMINATED
    if stop_reason is not None and stop_reason != "mission complete":
        return EXIT_INTERRUPTED  # signal SIGINT, "stop requested" (stop event, request_stop())
    if completed < count:
        return EXIT_VEHICLES_LOST
    return EXIT_OK


def percentiles(samples: list[float]) -> dict[str, float | int]:
    """count, p50, p99 and max of ``samples`` (s) in ms."""
    if not samples:
        return {"count": 0}
    a = np.asarray(samples) * 1e3
    return {"count": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


_percentiles = percentiles  # the name gcs_ptpf.agent imports


def accumulator(mission: Mission) -> MetricsAccumulator:
    """The metrics of ``mission``, as the simulator judges it."""
    law = mission.law
    return MetricsAccumulator(
        law.delta, law.gamma, law.position_envelope.rho_inf, law.position_envelope.settling_time,
        mission.obstacles.radius, a_max=law.controller.a_max,
        vehicle_numbers=[s.number for s in mission.vehicles.specs],
        **separation_settings(mission))


def record_tick(rec: TrajectoryRecorder, mission: Mission, t: float, P: NDArray, Q: NDArray,
                out: LawOutput, P_d: NDArray, obs: Obstacles | None) -> None:
    """One tick of the trajectory record: states ``P``, ``Q`` and the law's output."""
    m = mission.obstacles.count
    # xi of the states recorded (15), as the metrics judge them: in the reference setpoint
    # modes the law's own xi (out.terms) is the reference's, not the vehicle's
    law = mission.law
    xi1 = (P - out.q1 - law.delta) / out.rho1
    xi2 = (Q - out.terms.v - law.gamma) / out.rho2
    rec.append(t, P=P, Q=Q, u=out.u, q1=out.q1, v=out.terms.v, xi1=xi1,
               xi2=xi2, u_avoid=out.u_avoid, rho1=out.rho1, rho2=out.rho2, P_d=P_d,
               obstacles=obs.position[:m] if obs is not None else np.zeros((m, 3)),
               avoid_active=out.avoid_active[:, :m])


def run_result(runner: LiveRunner, acc: MetricsAccumulator, acc_t: MetricsAccumulator | None,
               rec: TrajectoryRecorder, rec_t: TrajectoryRecorder | None, ticks: int,
               missed: int) -> RunResult:
    """The flight's result: the judged metrics (telemetry; ground truth with ``acc_t``) with the
    loop's record (vehicles out, link counters, timings, the graph in force), the trajectories."""
    law = runner.mission.law
    numbers = [s.number for s in runner.mission.vehicles.specs]
    args = (law.delta, runner.mission.obstacles.radius,
            law.avoidance.dis_saf if law.avoidance else 0.0, law.position_envelope.settling_time,
            numbers)
    completed = runner._active.copy()  # in the loop to the end
    metrics = acc.result(completed)
    n, done = len(runner.links), int(completed.sum())
    code = exit_code(runner.stop_reason, done, n)
    extra = {
        "mission": runner.mission.name, "rate": runner.rate, "ticks": ticks, "missed_ticks": missed,
        "stop_reason": runner.stop_reason, "exit_code": code,
        "vehicles_completed": done, "vehicle_count": n,
        # the lost ones apart: when (mission s), why, where (mission ENU, last known)
        "vehicles_out": [{"vehicle": i + 1, "reason": h.reason, "t": h.lost_at,
                          "position": h.position, "last_sample_t": h.last_sample_t}
                         for i, h in enumerate(runner.health) if not h.active],
        "links": [link.counters.as_dict() for link in runner.links],
        "tick_ms": percentiles(runner.tick_times), "core_ms": percentiles(runner.core_times),
        "latency_ms": percentiles(runner.latencies),
        "graph": runner.graph_history,
    }
    metrics.update(extra, judged_from="telemetry")
    verdict = {"vehicles_completed": f"{done} of {n} vehicles completed",
               "all_vehicles_completed": done == n}
    metrics["verdict"].update(verdict)
    mt = None
    if acc_t is not None:
        mt = acc_t.result(completed)
        mt.update(extra, judged_from="ground truth")
        mt["verdict"].update(verdict)
    return RunResult(metrics, mt, rec.finish(*args), rec_t.finish(*args) if rec_t else None,
                     runner.events, ticks, missed, runner.opt.tlog_path,
                     {"tick": extra["tick_ms"], "core": extra["core_ms"], "latency": extra["latency_ms"]})


def write_sidecar(runner: LiveRunner, path: Path) -> None:
    """The replay sidecar, replaced atomically (a reader never sees half a file; a run killed
    while it is written leaves the previous one)."""
    atomic_write_text(path, json.dumps(runner.sidecar(), indent=1, default=str) + "\n")


