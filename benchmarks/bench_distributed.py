"""Distributed mode on one machine: zenoh latency, per-agent CPU, how many agents at 50 Hz.

For each N, a line formation (paper_flight's law, N vehicles 2 m apart) is flown twice against
N mock vehicles (one child process, real time, 1x):

- ``swarm``: ``gcs-ptpf swarm`` (N ``gcs-ptpf agent`` processes over zenoh on 127.0.0.1):
  missed ticks over all agents' ticks; zenoh one-way latency between agent processes (filter
  messages, the receiver's wall clock minus the sender's at publishing; per link p50 and p99, then
  the median of the p50s and the largest p99); per-agent CPU (its process time over its flight
  loop / that loop's wall time, in cores; median and max over agents);
- ``central``: one ``LiveRunner`` flying all N (``gcs-ptpf demo``'s path): missed ticks, the
  tick's p50/p99 (the loop's own work per tick) and its process CPU over the run.

"Runs at 50 Hz" = at most 1 % of the ticks missed. The mock shares the machine (it integrates
N vehicles at 250 Hz), so both columns include its load; the machine's load average is printed
with every row. Not a test: numbers depend on what else runs. Usage::

    .venv/bin/python benchmarks/bench_distributed.py                 # N = 6, 12, 18, 24; 10 s each
    .venv/bin/python benchmarks/bench_distributed.py --counts 6 12 --duration 8
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from machine import machine  # noqa: E402

SPACING = 2.0


def variant(n: int, folder: Path) -> Path:
    """paper_flight with ``n`` vehicles ``SPACING`` m apart (start box and rho0 widened to fit)."""
    text = (ROOT / "mission_configs" / "paper_flight.toml").read_text(encoding="utf-8")
    width = max(5.0, SPACING * n)
    subs = [(r"count = 6", f"count = {n}"),
            (r"offset_step = \[4\.0, 0\.0, 0\.0\]", f"offset_step = [{SPACING}, 0.0, 0.0]"),
            (r"high = \[5\.0, 5\.0, 0\.0\]", f"high = [{width}, 5.0, 0.0]"),
            (r"rho0 = \[25\.0, 6\.0, 4\.0\]", f"rho0 = [{max(25.0, width + 10.0)}, 6.0, 4.0]"),
            (r'name = "paper_flight"', f'name = "bench{n}"')]
    for pat, rep in subs:
        text, k = re.subn(pat, rep, text, count=1)
        assert k == 1, pat
    path = folder / f"bench{n}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def swarm_row(path: Path, out: Path, duration: float) -> dict[str, float]:
    from gcs_ptpf.agent.swarm import run_swarm

    res = run_swarm(path, out, mock=True, speedup=1.0, duration=duration, figures=False,
                    timeout=600.0)
    ticks = missed = 0
    p50s, p99s, cpu = [], [], []
    for r in res.reports:
        mt = r.get("metrics") or {}
        ticks += (mt.get("ticks") or 0) + (mt.get("missed_ticks") or 0)
        missed += mt.get("missed_ticks") or 0
        for ln in (r.get("distributed") or {}).get("links", []):
            lat = ln.get("latency_ms", {})
            if ln["kind"] == "filter" and lat.get("count"):
                p50s.append(lat["p50"])
                p99s.append(lat["p99"])
        if r.get("flight_cpu"):
            cpu.append(r["flight_cpu"][0] / r["flight_cpu"][1])
    return {"missed_pct": 100.0 * missed / max(ticks, 1), "lat_p50": float(np.median(p50s)),
            "lat_p99": float(max(p99s)), "cpu_med": float(np.median(cpu)) if cpu else float("nan"),
            "cpu_max": float(max(cpu)) if cpu else float("nan"), "load": os.getloadavg()[0]}


def central_row(path: Path, out: Path, duration: float) -> dict[str, float]:
    from gcs_ptpf.live.demo import run_demo
    from gcs_ptpf.mission import load_mission

    mission = load_mission(path)
    import gcs_ptpf.live.runner as live

    spent: list[float] = []
    fly = live.LiveRunner.fly

    def timed_fly(self: live.LiveRunner) -> object:  # the flight loop alone, as for the agents
        c0, w0 = time.process_time(), time.monotonic()
        try:
            return fly(self)
        finally:
            spent.extend([time.process_time() - c0, time.monotonic() - w0])

    live.LiveRunner.fly = timed_fly  # type: ignore[method-assign]
    try:
        res = run_demo(mission, out, 1.0, duration=duration, figures=False, status="none",
                       response=mission.vehicles.response[0].name)
    finally:
        live.LiveRunner.fly = fly  # type: ignore[method-assign]
    cpu = spent[0] / spent[1]
    m = res.metrics
    ticks = m["ticks"] + m["missed_ticks"]
    tick = m["tick_ms"]
    return {"missed_pct": 100.0 * m["missed_ticks"] / max(ticks, 1), "tick_p50": tick.get("p50", 0.0),
            "tick_p99": tick.get("p99", 0.0), "cpu": cpu, "load": os.getloadavg()[0]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[6, 12, 18, 24])
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    print(f"# {machine()}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"load {os.getloadavg()[0]:.1f} at start, {args.duration:g} s missions at 1x")
    print("| N | swarm missed % | zenoh p50 / p99 ms | agent CPU median / max (cores) | load | "
          "central missed % | central tick p50 / p99 ms | central CPU (cores) | load |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    best = 0
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.counts:
            path = variant(n, Path(tmp))
            s = swarm_row(path, Path(tmp) / f"swarm{n}", args.duration)
            c = central_row(path, Path(tmp) / f"central{n}", args.duration)
            if s["missed_pct"] <= 1.0:
                best = n
            print(f"| {n} | {s['missed_pct']:.2f} | {s['lat_p50']:.2f} / {s['lat_p99']:.1f} | "
                  f"{s['cpu_med']:.3f} / {s['cpu_max']:.3f} | {s['load']:.1f} | {c['missed_pct']:.2f} | "
                  f"{c['tick_p50']:.2f} / {c['tick_p99']:.2f} | {c['cpu']:.3f} | {c['load']:.1f} |",
                  flush=True)
    print(f"largest N with <= 1 % missed ticks (swarm): {best if best else 'none of those tried'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
