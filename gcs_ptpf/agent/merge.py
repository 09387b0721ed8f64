"""The swarm's one report from its agents' records: the same metrics.json keys and figures as
``gcs-ptpf run`` (the central loop's :class:`~gcs_ptpf.metrics.MetricsAccumulator` and
:class:`~gcs_ptpf.trajectory.TrajectoryRecorder`, fed tick by tick).

Agents tick on one mission grid (tick ``k`` is ``t = k h`` in every agent), so the records join
on the tick. A vehicle is judged at a tick if its agent recorded it active there; an agent that
died leaves its vehicle unjudged after its last row (as the central loop stops judging a vehicle
it lost). Ground truth (a mock swarm): each agent's row is judged on the truth sampled at that
agent's clock at the tick (the vehicles' simulated time), interpolated between the samples.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.agent.record import read_record
from gcs_ptpf.live.runner import _percentiles, exit_code
from gcs_ptpf.metrics import MetricsAccumulator, separation_settings
from gcs_ptpf.mission import Mission
from gcs_ptpf.trajectory import Trajectory, TrajectoryRecorder

Truth = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]  # t (T,), P, Q (T, N, 3)


def _accumulator(mission: Mission) -> MetricsAccumulator:
    law = mission.law
    return MetricsAccumulator(
        law.delta, law.gamma, law.position_envelope.rho_inf, law.position_envelope.settling_time,
        mission.obstacles.radius, a_max=law.controller.a_max,
        vehicle_numbers=[s.number for s in mission.vehicles.specs], **separation_settings(mission))


def _interp(truth: Truth, i: int, c: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    t, P, Q = truth
    Pi = np.stack([np.interp(c, t, P[:, i, a]) for a in range(3)], axis=1)
    Qi = np.stack([np.interp(c, t, Q[:, i, a]) for a in range(3)], axis=1)
    return Pi, Qi


def merge_records(mission: Mission, folders: dict[int, Path], truth: Truth | None = None
                  ) -> tuple[dict[str, Any], dict[str, Any] | None, Trajectory, Trajectory | None,
                             list[dict[str, Any]]]:
    """(metrics, metrics from truth, trajectory, truth trajectory, agent reports) of the
    agents whose output folders are ``folders`` (vehicle number -> folder)."""
    specs = mission.vehicles.specs
    n, m = len(specs), mission.obstacles.count
    numbers = [s.number for s in specs]
    recs: dict[int, dict[str, Any]] = {}
    reports: list[dict[str, Any]] = []
    for i, num in enumerate(numbers):
        f = folders.get(num)
        if f is not None and (f / "record.bin").exists():
            recs[i] = read_record(f / "record.bin")
        rp = f / "agent.json" if f is not None else None
        if rp is not None and rp.exists():
            reports.append(json.loads(rp.read_text(encoding="utf-8")))
        else:
            reports.append({"vehicle": num, "stop_reason": None, "no_report": True})
    ticks = np.unique(np.concatenate([r["tick"] for r in recs.values()])) if recs else np.zeros(0, int)
    law = mission.law
    h = 1.0 / mission.flight.rate
    truth_rows: dict[int, tuple[NDArray, NDArray]] = {}
    if truth is not None:
        for i, r in recs.items():
            truth_rows[i] = _interp(truth, i, r["clock"])
    acc, acc_t = _accumulator(mission), (_accumulator(mission) if truth is not None else None)
    rec = TrajectoryRecorder(n, m, max(len(ticks), 1))
    rec_t = TrajectoryRecorder(n, m, max(len(ticks), 1)) if truth is not None else None
    pos = {i: dict(zip(r["tick"].tolist(), range(len(r["tick"])), strict=True)) for i, r in recs.items()}
    keys = ("P", "Q", "q1", "v", "u", "u_avoid")
    cur = {k: np.zeros((n, 3)) for k in keys}
    cur_t = {"P": np.zeros((n, 3)), "Q": np.zeros((n, 3))}
    sat, nonf, norm = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n)
    act = np.zeros((n, m), bool)
    rho1, rho2 = law.position_envelope.rho(0.0), law.velocity_envelope.rho(0.0)
    last_active = np.zeros(n, bool)
    last_tick = np.full(n, -1)
    for k in ticks.tolist():
        t = k * h
        active = np.zeros(n, bool)
        for i, r in recs.items():
            row = pos[i].get(k)
            if row is None:
                continue
            for key in keys:
                cur[key][i] = r[key][row]
            sat[i], nonf[i] = r["saturated"][row] > 0.5, r["nonfinite"][row] > 0.5
            norm[i] = r["raw_norm"][row]
            act[i] = r["avoid_active"][row]
            rho1, rho2 = r["rho1"][row], r["rho2"][row]
            active[i] = r["active"][row] > 0.5
            last_active[i], last_tick[i] = active[i], k
            if i in truth_rows:
                cur_t["P"][i], cur_t["Q"][i] = truth_rows[i][0][row], truth_rows[i][1][row]
        obs = mission.obstacles.at(t) if m else None
        o_pos = obs.position if obs is not None else None
        P_d = mission.reference.position(t)
        args = (cur["q1"], cur["v"], rho1, rho2, P_d, cur["u"], o_pos, act, sat, nonf, norm)
        acc.update(t, cur["P"], cur["Q"], *args, active=active.copy())
        _append(rec, t, cur["P"], cur["Q"], cur, rho1, rho2, P_d, o_pos, act, law, m)
        if acc_t is not None and rec_t is not None:
            acc_t.update(t, cur_t["P"], cur_t["Q"], *args, active=active.copy())
            _append(rec_t, t, cur_t["P"], cur_t["Q"], cur, rho1, rho2, P_d, o_pos, act, law, m)
    # completed: in its agent's loop at its last tick, and that agent ended normally (its report
    # written: not killed), as the central loop counts the vehicles still in its loop at the end
    # (not by tick: a loop that fell behind at the end skips its last ticks)
    done = np.array([r.get("stop_reason") is not None for r in reports])
    completed = last_active & done & (last_tick >= 0)
    extra = _extra(mission, reports, completed)
    metrics = acc.result(completed)
    metrics.update(extra, judged_from="telemetry")
    verdict = {"vehicles_completed": f"{int(completed.sum())} of {n} vehicles completed",
               "all_vehicles_completed": bool(completed.all())}
    metrics["verdict"].update(verdict)
    mt = None
    args_f = (law.delta, mission.obstacles.radius, law.avoidance.dis_saf if law.avoidance else 0.0,
              law.position_envelope.settling_time, numbers)
    if acc_t is not None:
        mt = acc_t.result(completed)
        mt.update(extra, judged_from="ground truth")
        mt["verdict"].update(verdict)
    return (metrics, mt, rec.finish(*args_f), rec_t.finish(*args_f) if rec_t is not None else None,
            reports)


def _append(rec: TrajectoryRecorder, t: float, P: NDArray, Q: NDArray, cur: dict[str, NDArray],
            rho1: NDArray, rho2: NDArray, P_d: NDArray, o_pos: NDArray | None, act: NDArray,
            law: Any, m: int) -> None:
    xi1 = (P - cur["q1"] - law.delta) / rho1
    xi2 = (Q - cur["v"] - law.gamma) / rho2
    rec.append(t, P=P, Q=Q, u=cur["u"], q1=cur["q1"], v=cur["v"], xi1=xi1, xi2=xi2,
               u_avoid=cur["u_avoid"], rho1=rho1, rho2=rho2, P_d=P_d,
               obstacles=o_pos[:m] if o_pos is not None else np.zeros((m, 3)), avoid_active=act[:, :m])


def _graph_history(mission: Mission, agents: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """metrics.json's ``graph`` (as ``run`` writes it): the mission's graph, then each change of
    the lost set, dated by the first agent that declared it (agents may disagree for a tick or
    two; each one's own repairs are in ``distributed.agents[*].events``)."""
    from gcs_ptpf.core.repair import graph_record, repair_graph
    from gcs_ptpf.core.topology import TopologyError

    changes = sorted((float(e["t"]), tuple(sorted(e.get("lost", [])))) for a in agents
                     for e in a["events"] if e.get("kind") == "graph_repair")
    out = [graph_record(0.0, mission.law.graph)]
    current: tuple[int, ...] = ()
    for t, lost in changes:
        if lost == current:
            continue
        current = lost
        try:
            g = repair_graph(mission.law.graph, [v - 1 for v in lost]).graph if lost else mission.law.graph
        except TopologyError:
            continue
        out.append(graph_record(t, g))
    return out


def _extra(mission: Mission, reports: list[dict[str, Any]], completed: NDArray[np.bool_]
           ) -> dict[str, Any]:
    """The run-level keys of ``gcs-ptpf run``'s metrics, summed over the agents, plus
    ``distributed`` (per agent: filter ticks exact, extrapolated, losses, link statistics)."""
    ms = [r.get("metrics") or {} for r in reports]
    reasons = [r.get("stop_reason") for r in reports]
    stop = next((s for s in reasons if s not in (None, "mission complete")), "mission complete")
    n, done = len(reports), int(completed.sum())
    out_list: list[dict[str, Any]] = []
    for r, mi in zip(reports, ms, strict=True):
        vo = mi.get("vehicles_out") or []
        out_list.extend(vo)
        if not mi and not completed[reports.index(r)]:
            out_list.append({"vehicle": r["vehicle"], "t": None,
                             "reason": "its agent ended without a report (killed or failed)",
                             "position": None, "last_sample_t": None})
    links: list[dict[str, Any]] = []
    for mi in ms:
        links.extend(mi.get("links") or [])
    zl: list[float] = []
    dist = []
    for r in reports:
        d = r.get("distributed") or {}
        for ln in d.get("links", []):
            lat = ln.get("latency_ms", {})
            if lat.get("count"):
                zl.append(lat["p50"] * 1e-3)
        dist.append({"vehicle": r["vehicle"], **{k: v for k, v in d.items() if k != "links"},
                     "links": d.get("links", []),
                     "events": [e for e in r.get("events", []) if e.get("kind") in (
                         "neighbour_lost", "neighbour_rejoined", "graph_repair", "graph_repair_failed",
                         "joined_late")]})

    def worst(key: str) -> dict[str, Any]:
        vals = [mi.get(key) or {} for mi in ms if (mi.get(key) or {}).get("count")]
        if not vals:
            return {"count": 0}
        return {"count": int(sum(v["count"] for v in vals)),
                "p50": float(np.median([v["p50"] for v in vals])),
                "p99": float(max(v["p99"] for v in vals)), "max": float(max(v["max"] for v in vals))}

    return {"mission": mission.name, "rate": mission.flight.rate, "graph": _graph_history(mission, dist),
            "ticks": int(max([mi.get("ticks") or 0 for mi in ms] or [0])),
            "missed_ticks": int(sum(mi.get("missed_ticks") or 0 for mi in ms)),
            "stop_reason": stop, "exit_code": exit_code(stop, done, n),
            "vehicles_completed": done, "vehicle_count": n, "vehicles_out": out_list,
            "links": links, "tick_ms": worst("tick_ms"), "core_ms": worst("core_ms"),
            "latency_ms": worst("latency_ms"),
            "distributed": {"agents": dist, "zenoh_latency_ms_p50_per_link": _percentiles(zl)}}
