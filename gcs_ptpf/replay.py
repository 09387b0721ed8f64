"""``gcs-ptpf replay LOG.tlog [--mission M.toml] --out DIR``: re-run the law on a recorded flight.

Without a mission: a summary of the log (vehicles, durations, modes, rates, gaps) and a track
figure (:mod:`gcs_ptpf.tlog.summary`).

With a mission: open loop, the filters and the controller are fed exactly what the live loop
received, in the order it received it. The log is walked record by record; each vehicle's latest
LOCAL_POSITION_NED is kept (as the live link does, dropping non-finite ones and other systems');
every burst of our own SET_POSITION_TARGET_LOCAL_NED with one ``time_boot_ms`` is one control
tick, at mission time ``k / rate`` (``time_boot_ms`` carries ``k / rate`` in ms). At each tick the
law runs on the latest states and its command is compared with what was sent, in the float32
the packet carried. For our own logs the sidecar ``<log>.json`` supplies the frames, the rate and
any widened envelope, so the replay reproduces every setpoint exactly. For a log from another
ground station the frames come from the logged GPS_GLOBAL_ORIGIN, the ticks from its setpoints
(or, if there are none, from the mission rate over the vehicles' local positions).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.cli_types import finite_float
from gcs_ptpf.core.controller import ControlTerms
from gcs_ptpf.core.envelope import Envelope
from gcs_ptpf.core.law import FormationLaw, LawOutput
from gcs_ptpf.core.repair import repair_graph
from gcs_ptpf.errors import LogFormatError, MissionError
from gcs_ptpf.frames import Geodetic, VehicleFrames
from gcs_ptpf.live.setpoint import SetpointShaper
from gcs_ptpf.metrics import MetricsAccumulator, separation_settings
from gcs_ptpf.mission import Mission, load_mission
from gcs_ptpf.tlog.reader import TelemetryLog, read_tlog
from gcs_ptpf.trajectory import Trajectory, TrajectoryRecorder

MARKER = b"gcs-ptpf: mission start"


@dataclass
class ReplayResult:
    metrics: dict[str, Any]
    trajectory: Trajectory
    commands: NDArray[np.float64]  # (K, N, 3) replayed, local NED
    recorded: NDArray[np.float64]  # (K, N, 3) sent, local NED (NaN where nothing was sent)
    ticks: NDArray[np.float64]  # (K,) mission time of each tick
    comparison: dict[str, Any]


def _sidecar(log_path: Path) -> dict[str, Any] | None:
    p = Path(str(log_path) + ".json")
    if not p.exists():
        return None
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise LogFormatError(f"{p}: unreadable replay sidecar: {exc}") from exc


def replay(log: TelemetryLog, mission: Mission, sidecar: dict[str, Any] | None = None) -> ReplayResult:
    """Re-run ``mission``'s law on ``log`` (see module doc)."""
    n = mission.vehicles.count
    gcs = int(sidecar["gcs_system_id"]) if sidecar else mission.flight.gcs_system_id
    sysids = [int(s) for s in sidecar["sysids"]] if sidecar else mission.vehicles.sysids
    if len(sysids) != n:
        raise MissionError(f"{mission.source}: vehicles.count: the log's run had {len(sysids)} vehicles")
    if len(set(sysids)) != n:  # past 255 vehicles ids repeat per link; the .tlog records no link
        raise MissionError(f"{mission.source}: vehicles: system ids repeat across links ({n} vehicles), "
                           "so the log cannot tell their frames apart: replay needs distinct ids")
    index = {s: i for i, s in enumerate(sysids)}
    rate = float(sidecar["rate"]) if sidecar else mission.flight.rate
    h = 1.0 / rate
    if sidecar and "position_rho0" in sidecar:
        pe = mission.law.position_envelope
        rho0 = np.asarray(sidecar["position_rho0"], dtype=float)
        if not np.array_equal(rho0, pe.rho0):
            env = Envelope.create(rho0, pe.rho_inf, pe.l, pe.settling_time)
            mission = replace(mission, law=replace(mission.law, position_envelope=env))

    # Everything we need, as (record index, kind, row) in file order.
    lp = log.table("LOCAL_POSITION_NED")
    sp = log.table("SET_POSITION_TARGET_LOCAL_NED")
    og = log.table("GPS_GLOBAL_ORIGIN")
    st = log.table("STATUSTEXT")
    start_record = -1
    for r, sysid, text in zip(st.record, st.sysid, st["text"], strict=True):
        raw = text.tobytes() if hasattr(text, "tobytes") else bytes(text)
        if int(sysid) == gcs and raw.rstrip(b"\0").startswith(MARKER):
            start_record = int(r)
    ours = (sp.sysid == gcs) & np.isin(sp["target_system"], sysids)
    sp = sp.select(np.flatnonzero(ours & (sp.record > start_record)))
    events = np.concatenate([
        np.stack([lp.record, np.zeros(len(lp), np.int64), np.arange(len(lp))], axis=1),
        np.stack([og.record, np.ones(len(og), np.int64), np.arange(len(og))], axis=1),
        np.stack([sp.record, np.full(len(sp), 2, np.int64), np.arange(len(sp))], axis=1),
    ])
    events = events[np.argsort(events[:, 0], kind="stable")]
    if sidecar:
        fr = sidecar["frames"]
        frames: VehicleFrames | None = VehicleFrames(np.array(fr["rotations"]), np.array(fr["offsets"]))
    else:
        frames = None
    origins: list[Geodetic | None] = [None] * n
    ned = np.full((n, 6), np.nan)
    lp_cols = np.stack([lp[c] for c in ("x", "y", "z", "vx", "vy", "vz")], axis=1).astype(float) \
        if len(lp) else np.zeros((0, 6))
    sp_ms = sp["time_boot_ms"].astype(np.int64) if len(sp) else np.zeros(0, np.int64)
    sp_acc = np.stack([sp[c] for c in ("afx", "afy", "afz")], axis=1).astype(float) if len(sp) \
        else np.zeros((0, 3))
    law = FormationLaw(mission.law)
    law.start(0.0)
    # graph repairs of the run (vehicles lost): installed after the tick they happened in, as
    # the live loop does (docs/graph-repair.md)
    repairs = sorted((float(e["t"]), [int(v) - 1 for v in e["lost"]])
                     for e in (sidecar or {}).get("events", []) if e.get("kind") == "graph_repair")
    rate = float(sidecar["rate"]) if sidecar and "rate" in sidecar else mission.flight.rate
    shaper = SetpointShaper(mission, n, 1.0 / rate)
    acc = MetricsAccumulator(
        mission.law.delta, mission.law.gamma, mission.law.position_envelope.rho_inf,
        mission.law.position_envelope.settling_time, mission.obstacles.radius,
        a_max=mission.law.controller.a_max, vehicle_numbers=[s.number for s in mission.vehicles.specs],
        **separation_settings(mission))
    rec = TrajectoryRecorder(n, mission.obstacles.count, 1024)
    replayed: list[NDArray] = []
    recorded: list[NDArray] = []
    ticks: list[float] = []
    current_ms: int | None = None
    tick: dict[str, Any] = {}
    m_obs = mission.obstacles.count

    def state_of(rows: NDArray[np.int64]) -> tuple[NDArray, NDArray]:
        assert frames is not None
        return frames.rows_to_mission(rows, ned[rows, :3], ned[rows, 3:])

    def answer(rows: NDArray[np.int64], sent: bool = True) -> None:
        """What the live loop computed for these vehicles, from their latest states (``sent``:
        answered, so the setpoint modes' reference advances, as in the live loop)."""
        assert frames is not None
        t, obs = tick["t"], tick["obs"]
        Pr, Qr = state_of(rows)
        if sent:
            PL, QL = shaper.law_state(rows, Pr, Qr)
            o = law.command_rows(t, rows, PL, QL, obs)
            u = shaper.commit(rows, o.u)[2]
        else:
            o = law.command_rows(t, rows, Pr, Qr, obs)
            u = o.u
        tick["P"][rows], tick["Q"][rows], tick["u"][rows], tick["u_av"][rows] = Pr, Qr, u, o.u_avoid
        tick["terms"][:, rows] = o.terms.data
        tick["act"][rows], tick["nonf"][rows] = o.avoid_active, o.nonfinite
        tick["sat"][rows], tick["norm"][rows] = o.saturated, o.raw_norm
        tick["rho"] = (o.rho1, o.rho2)
        tick["cmd"][rows] = frames.rows_vector_to_local(rows, u)
        tick["done"][rows] = True

    def finish_tick() -> None:
        if not tick:
            return
        rest = np.flatnonzero(~tick["done"])
        if rest.size:  # vehicles out of the loop: recorded, not sent
            answer(rest, sent=False)
        replayed.append(tick["cmd"])
        recorded.append(tick["sent"])
        t, obs = tick["t"], tick["obs"]
        st = law.state
        assert st is not None
        rho1, rho2 = tick["rho"]
        out = LawOutput(t, tick["u"], ControlTerms(tick["terms"]), rho1, rho2, st.data[0].copy(),
                        st.data[1].copy(), tick["u_av"], tick["act"], tick["nonf"], tick["sat"],
                        tick["norm"])
        P_d = mission.reference.position(t)
        o = obs.position if obs is not None else None
        P, Q = tick["P"], tick["Q"]
        acc.update(t, P, Q, out.q1, out.terms.v, out.rho1, out.rho2, P_d, out.u, o,
                   out.avoid_active, out.saturated, out.nonfinite, out.raw_norm)
        rec.append(t, P=P, Q=Q, u=out.u, q1=out.q1, v=out.terms.v, xi1=out.terms.xi1,
                   xi2=out.terms.xi2, u_avoid=out.u_avoid, rho1=out.rho1, rho2=out.rho2,
                   P_d=P_d, obstacles=o if o is not None else np.zeros((0, 3)),
                   avoid_active=out.avoid_active)

    for _record, kind, row in events:
        if kind == 0:
            i = index.get(int(lp.sysid[row]))
            if i is not None and np.all(np.isfinite(lp_cols[row])):
                ned[i] = lp_cols[row]
        elif kind == 1:
            i = index.get(int(og.sysid[row]))
            if i is not None:
                with contextlib.suppress(ValueError):  # an invalid origin: keep the last good one
                    origins[i] = Geodetic.from_mavlink(int(og["latitude"][row]), int(og["longitude"][row]),
                                                       int(og["altitude"][row]))
        else:
            i = index.get(int(sp["target_system"][row]))
            if i is None:
                continue
            ms = int(sp_ms[row])
            if ms != current_ms:  # a new tick: close the last, advance the filters once
                finish_tick()
                current_ms = ms
                if frames is None:
                    frames = _frames_from(mission, origins)
                t = round(ms * 1e-3 / h) * h
                while repairs and repairs[0][0] < t - 1e-9:
                    law.replace_graph(repair_graph(mission.law.graph, repairs.pop(0)[1]))
                law.advance(t)
                ticks.append(t)
                tick = {
                    "t": t, "obs": mission.obstacles.at(t) if m_obs else None,
                    "P": np.zeros((n, 3)), "Q": np.zeros((n, 3)), "u": np.zeros((n, 3)),
                    "u_av": np.zeros((n, 3)), "terms": np.zeros((7, n, 3)),
                    "act": np.zeros((n, m_obs), dtype=bool), "nonf": np.zeros(n, dtype=bool),
                    "sat": np.zeros(n, dtype=bool), "norm": np.zeros(n), "rho": None,
                    "cmd": np.full((n, 3), np.nan), "sent": np.full((n, 3), np.nan),
                    "done": np.zeros(n, dtype=bool),
                }
            if not tick["done"][i]:
                answer(np.array([i]))
            tick["sent"][i] = sp_acc[row]
    finish_tick()
    if not ticks:
        raise LogFormatError(f"{log.name}: no setpoints from system {gcs} after the mission start: "
                             "nothing to replay (is this a log of a gcs-ptpf run?)")
    R = np.array(replayed)
    S = np.array(recorded)
    comparison = compare(R, S, [s.number for s in mission.vehicles.specs])
    metrics = acc.result()
    metrics.update(mission=mission.name, judged_from="recorded telemetry", ticks=len(ticks),
                   replay=comparison)
    law_cfg = mission.law
    traj = rec.finish(law_cfg.delta, mission.obstacles.radius,
                      law_cfg.avoidance.dis_saf if law_cfg.avoidance else 0.0,
                      law_cfg.position_envelope.settling_time, [s.number for s in mission.vehicles.specs])
    return ReplayResult(metrics, traj, R, S, np.array(ticks), comparison)


def _frames_from(mission: Mission, origins: list[Geodetic | None]) -> VehicleFrames:
    rots, offs = [], []
    for i, spec in enumerate(mission.vehicles.specs):
        if spec.local_offset is not None:
            f = VehicleFrames.from_offsets([spec.local_offset])
        else:
            o = spec.local_origin or origins[i]
            if o is None:
                raise LogFormatError(f"vehicle {spec.number}: no GPS_GLOBAL_ORIGIN in the log and no "
                                     "vehicle.local_origin/local_offset in the mission")
            f = VehicleFrames.from_origins([o], mission.origin)
        rots.append(f.rotations[0])
        offs.append(f.offsets[0])
    return VehicleFrames(np.array(rots), np.array(offs))


def compare(replayed: NDArray, recorded: NDArray, numbers: list[int]) -> dict[str, Any]:
    """Max and RMS deviation per vehicle and axis (N, E, D) between replayed and sent commands.

    The sent values are float32 (the packet's type); the replay is cast to float32 first, so a
    bit-exact reproduction compares as 0.
    """
    r32 = replayed.astype(np.float32).astype(np.float64)
    diff = r32 - recorded
    sent = np.isfinite(recorded)
    per = []
    for i, num in enumerate(numbers):
        d = diff[:, i, :]
        m = sent[:, i, :]
        row: dict[str, Any] = {"vehicle": num, "samples": int(m[:, 0].sum())}
        for k, ax in enumerate("NED"):
            v = d[m[:, k], k]
            row[f"max_{ax}"] = float(np.abs(v).max()) if v.size else None
            row[f"rms_{ax}"] = float(math.sqrt(np.mean(v * v))) if v.size else None
        per.append(row)
    allv = np.abs(diff[sent])
    return {"vehicles": per, "max_deviation": float(allv.max()) if allv.size else None,
            "compared": int(sent[..., 0].sum())}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="telemetry log (.tlog)")
    parser.add_argument("--mission", type=Path, help="mission TOML: re-run its controller on the log")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default out/replay-<log>)")
    parser.add_argument("--origin", type=finite_float, nargs=3, metavar=("LAT", "LON", "ALT"),
                        help="mission-frame origin for the summary's tracks (default: the log's home)")
    parser.add_argument("--no-figures", action="store_true")


def run(args: argparse.Namespace) -> int:
    out = args.out or Path("out") / f"replay-{args.log.stem}"
    if args.mission is None:
        from gcs_ptpf.tlog.summary import print_summary, summarise_to_dir

        origin = Geodetic(*args.origin) if args.origin else None
        summary = summarise_to_dir(args.log, out, origin=origin)
        print_summary(summary)
        print(f"wrote {out / 'summary.json'} and {out / 'tracks.png'}")
        return 0
    mission = load_mission(args.mission)
    log = read_tlog(args.log, gcs_sysids=(mission.flight.gcs_system_id,))
    result = replay(log, mission, _sidecar(args.log))
    from gcs_ptpf.sim.outputs import write_run_outputs

    field_paths = {}
    if mission.spray is not None:  # a field job: coverage from the flown tracks
        from gcs_ptpf.field.report import add_field_outputs

        field_paths = add_field_outputs(mission, result.metrics, result.trajectory, out,
                                        figures=not args.no_figures)
    paths = field_paths | write_run_outputs(out, result.metrics, result.trajectory,
                              a_max=mission.law.controller.a_max, figures=not args.no_figures)
    c = result.comparison
    print(f"replayed {result.metrics['ticks']} ticks; compared {c['compared']} setpoints: max deviation "
          f"{c['max_deviation']} m/s^2")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0
