"""Live-loop timing: control core, whole tick, telemetry-to-setpoint latency, and the floor.

For N mock vehicles (a line formation flown at 50 Hz; the mock in a child process at 1x, real
time; the ground station on the wall clock, as against real vehicles) the real
:class:`~gcs_ptpf.live.runner.LiveRunner` flies a short mission over loopback UDP and this
script reports, over the mission's ticks, p50/p99 of:

(a) ``core``: the control law alone, ``FormationLaw.step`` (RunResult.tick_stats["core"]);
(b) ``tick``: from "the tick starts" (every vehicle's sample is in, or the deadline passed) to
    "the last setpoint has left": frame conversion of the N states, the law, supervision,
    conversion of the N commands to each vehicle's NED, and the N SET_POSITION_TARGET_LOCAL_NED
    encodes + sendto (tick_stats["tick"]). It does NOT include decoding telemetry: the loop
    decodes while it waits for the tick, so that is reported on its own as
(b') ``decode``: the time spent in ``VehicleLink.poll`` (recvfrom + pymavlink parse + state
    update) between two ticks, measured here by wrapping every link's poll;
(c) ``latency``: per vehicle and tick, from the moment its latest LOCAL_POSITION_NED was
    decoded (``LocalState.received``) to the moment the tick's last setpoint was sent (the
    runner's tick_stats["latency"]); it includes waiting for the other vehicles' samples of
    that tick and all of (b), not the kernel's receive path nor the parse of that packet;
    split into
(c') ``react``: from the decode of the tick's *last* sample to the last setpoint sent (the
    loop's own reaction time), and ``spread``: between the tick's first and last sample (how
    far apart the vehicles sample: their phases, not the ground station's work);
(d) ``floor``: in the same run and process, right after every FLOOR_EVERY-th tick, encoding
    and sending N setpoints with bare pymavlink (``mav.set_position_target_local_ned_send`` on N
    udpout connections to N loopback sockets that a separate process waits on, as the mock
    waits on its vehicles' sockets): the cost of the N sends alone;

and the ratios (b)/(d) and (b + b')/(d), the tick with the decoding of its samples (p50/p50,
p99/p99). Targets: at N = 50, p99 latency < 5 ms; the tick within 2x of the floor.

This machine's scheduler (a VM on shared cores) freezes every process now and then for 10-100
ms (an idle ``sleep(0.001)`` loop oversleeps > 10 ms about twice a second). A probe process
records those freezes (1 ms sleeps that overslept > STALL) on the system-wide monotonic clock;
every number is reported over all ticks and, after the slash-free "clean" columns, over the
ticks whose measured interval did not overlap a freeze. Not a test: the numbers depend on the
machine and on what else runs. Usage::

    .venv/bin/python benchmarks/bench_live.py                   # N = 6, 50, 200; 12 s each
    .venv/bin/python benchmarks/bench_live.py --counts 50 --duration 20
    .venv/bin/python benchmarks/bench_live.py --counts 50 --profile   # cProfile of the GCS loop
"""

from __future__ import annotations

import argparse
import ast
import cProfile
import datetime
import io
import os
import platform
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from machine import machine  # benchmarks/machine.py (scripts run from this folder)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FLOOR_EVERY = 4  # ticks
STALL = 0.004  # s of oversleep on a 1 ms sleep: the machine did not run the probe

#: N UDP sockets drained by one epoll loop, as the mock serves its vehicles: the floor's sends
#: wake a waiting receiver exactly as the real ones wake the mock (a kernel cost in sendto that a
#: socket nobody waits on would hide: measured 0.50 vs 0.73 ms p50 for 50 sends). Prints the ports.
SINK = """
import selectors, socket, sys
sel, socks = selectors.DefaultSelector(), []
for _ in range(int(sys.argv[1])):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    socks.append(s)
    sel.register(s, selectors.EVENT_READ)
sel.register(sys.stdin, selectors.EVENT_READ)
print(",".join(str(s.getsockname()[1]) for s in socks), flush=True)
while True:
    for key, _ in sel.select(1.0):
        if key.fileobj is sys.stdin:
            raise SystemExit(0)
        try:
            while True:
                key.fileobj.recv(65535)
        except BlockingIOError:
            pass
"""

#: Sleeps 1 ms at a time until stdin closes; prints the oversleeps as (start, end) intervals.
PROBE = f"""
import select, sys, time
out, t = [], time.monotonic()
while not select.select([sys.stdin], [], [], 0.001)[0]:
    n = time.monotonic()
    if n - t > 0.001 + {STALL}:
        out.append((t, n))
    t = n
print(repr(out))
"""


def line_mission(n: int, duration: float, rate: float = 50.0) -> Any:
    """N vehicles in a line formation 4 m apart along X, flying north at 1 m/s, 3 m up; they
    start on the ground under their slots (small initial errors), chain topology, no obstacles."""
    from gcs_ptpf.mission import parse_mission

    # past 255 vehicles the system ids repeat, one vehicle per link (docs/missions.md)
    doc = {
        "mission": {"name": f"line{n}", "duration": duration},
        "reference": {"kind": "line", "start": [0.0, 0.0, 3.0], "velocity": [0.0, 1.0, 0.0]},
        "vehicles": {"count": n, "a_max": 10.0, "lag": 0.05, "ground": True,
                     "spawn": {"kind": "line", "start": [4.0, 0.0, 0.0], "step": [4.0, 0.0, 0.0]}},
        "formation": {"offset_step": [4.0, 0.0, 0.0], "velocity_offset": [0.0, 1.0, 0.0]},
        "topology": {"kind": "chain"},
        "envelope": {
            "position": {"rho0": [3.0, 3.0, 4.0], "rho_inf": [1.0, 1.0, 1.0], "l": [0.01, 0.01, 0.01],
                         "settling_time": [6.0, 6.0, 8.0]},
            "velocity": {"rho0": [4.5, 4.5, 4.5], "rho_inf": [3.0, 3.0, 3.0], "l": [0.01, 0.01, 0.01],
                         "settling_time": [3.0, 3.0, 3.0]},
        },
        "controller": {"K1": [2.5, 2.5, 2.5], "K2": [8.0, 8.0, 8.0], "v_max": 2.5, "a_max": 10.0},
        "avoidance": {"enabled": False},
        "control": {"rate": rate},
        "flight": {"telemetry_timeout": 0.5},
    }
    return parse_mission(doc, source=f"<line formation of {n}>")


def pct(samples: Any) -> dict[str, float]:
    a = np.asarray(samples, dtype=float) * 1e3
    if a.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "count": 0}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "count": int(a.size)}


def overlaps(start: np.ndarray, end: np.ndarray, stalls: np.ndarray) -> np.ndarray:
    """For intervals [start, end] (monotonic s), whether each overlaps one of the stalls."""
    if stalls.size == 0:
        return np.zeros(start.shape, dtype=bool)
    s0, s1 = stalls[:, 0], stalls[:, 1]
    k = np.searchsorted(s0, end, side="right")  # stalls starting before the interval ends
    hit = np.zeros(start.shape, dtype=bool)
    has = k > 0
    # the latest stall starting before `end` ends after `start`? (stalls do not nest)
    hit[has] = s1[k[has] - 1] > start[has]
    return hit


def load_runner(path: str | None) -> Any:
    """LiveRunner from gcs_ptpf.live.runner, or from another copy of runner.py (a baseline)."""
    if path is None:
        from gcs_ptpf.live.runner import LiveRunner

        return LiveRunner
    import importlib.util

    spec = importlib.util.spec_from_file_location("baseline_runner", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.LiveRunner


def run_one(n: int, duration: float, speedup: float, profile: bool, tlog: bool = True,
            baseline: str | None = None, rate: float = 50.0, physics_rate: float | None = None
            ) -> dict[str, Any]:
    from pymavlink import mavutil

    from gcs_ptpf.live.command import open_links
    from gcs_ptpf.live.runner import RunOptions
    from gcs_ptpf.tlog.writer import TlogWriter
    from sitl_mock.process import MockProcess

    LiveRunner = load_runner(baseline)
    mission = line_mission(n, duration, rate)
    sink = subprocess.Popen([sys.executable, "-c", SINK, str(n)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    assert sink.stdout is not None
    sink_ports = [int(p) for p in sink.stdout.readline().split(",")]
    floor_conns = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{p}", source_system=255,
                                              source_component=190) for p in sink_ports]
    tmp = tempfile.TemporaryDirectory(prefix="bench_live_")
    writer = TlogWriter(Path(tmp.name) / "run.tlog") if tlog else None

    class BenchRunner(LiveRunner):
        """LiveRunner + per-tick monotonic stamps, decode time, and the bare-pymavlink floor."""

        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            self.flying = False
            self.decode_acc = 0.0
            self.decode: list[float] = []
            self.tick_start: list[float] = []  # monotonic
            self.tick_end: list[float] = []
            self.oldest: list[float] = []  # oldest sample's receive time at the tick
            self.newest: list[float] = []
            self.floor: list[tuple[float, float]] = []  # (start, end) monotonic
            self._k = 0
            for link in self.links:
                link.poll = self._timed(link.poll)  # type: ignore[method-assign]

        def _timed(self, poll: Any) -> Any:
            def timed(*a: Any, **k: Any) -> int:
                t0 = time.perf_counter()
                try:
                    return poll(*a, **k)
                finally:
                    self.decode_acc += time.perf_counter() - t0
            return timed

        def _mark_start(self, t0: float) -> None:
            super()._mark_start(t0)
            self.flying = True
            self.decode_acc = 0.0

        def _dispatch(self, *a: Any, **k: Any) -> Any:
            if self.flying:  # a tick starts: what was decoded since the last one
                self.tick_start.append(time.monotonic())
                self.decode.append(self.decode_acc)
                self.decode_acc = 0.0
            res = super()._dispatch(*a, **k)
            rec = [link.local.received for link in self.links if link.local]
            self.oldest.append(min(rec))
            self.newest.append(max(rec))
            self.tick_end.append(time.monotonic())  # the tick's last setpoint is out
            return res

        def _record(self, rec: Any, t: float, P: Any, Q: Any, out: Any, P_d: Any, obs: Any) -> None:
            super()._record(rec, t, P, Q, out, P_d, obs)
            self._k += 1
            if self._k % FLOOR_EVERY == 0:  # after the tick is done and timed: the floor
                ms = round(t * 1000.0)
                t0 = time.monotonic()
                for c in floor_conns:
                    c.mav.set_position_target_local_ned_send(
                        ms, 1, 1, 1, 0x0C3F, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3, 0.0, 0.0)
                self.floor.append((t0, time.monotonic()))

    prof = cProfile.Profile() if profile else None
    probe = subprocess.Popen([sys.executable, "-c", PROBE], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                             text=True)
    try:
        mock_kw: dict[str, Any] = {"physics_rate": physics_rate} if physics_rate else {}
        cpu0 = os.times()
        with MockProcess(mission=mission, speedup=speedup, telemetry_rate=mission.flight.rate,
                         start_timeout=300.0, **mock_kw) as mp:
            eps = {s.number: f"udpin:127.0.0.1:{mp.send_port(i)}"
                   for i, s in enumerate(mission.vehicles.specs)}
            links = open_links(mission, writer.write if writer is not None else None, eps)
            opts = RunOptions(speedup=speedup, clock="vehicle" if speedup != 1.0 else "wall", status="none",
                              install_signal_handlers=False, startup_timeout=120.0)
            runner = BenchRunner(mission, links, opts, writer)
            try:
                if prof is not None:
                    prof.enable()
                result = runner.run()
            finally:
                if prof is not None:
                    prof.disable()
                for link in links:
                    link.close()
        mock_final = mp.final
        cpu1 = os.times()
    finally:
        out, _ = probe.communicate("x\n", timeout=30)
        for c in floor_conns:
            c.close()
        sink.communicate("x\n", timeout=30)
        if writer is not None:
            writer.close()
        tmp.cleanup()
    stalls = np.array(sorted(ast.literal_eval(out.strip() or "[]")), dtype=float).reshape(-1, 2)
    r = runner
    k = min(len(r.tick_start), len(r.tick_end), len(r.tick_times), len(r.core_times))
    ts, te = np.array(r.tick_start[:k]), np.array(r.tick_end[:k])
    oldest = np.array(r.oldest[:k])
    newest = np.array(r.newest[:k])
    lat = np.array(r.latencies[: k * n]).reshape(k, n) if len(r.latencies) >= k * n else None
    stalled = overlaps(np.minimum(oldest, ts), te, stalls)  # anything from the oldest sample to the send
    fl = np.array(r.floor, dtype=float).reshape(-1, 2)
    fl_stalled = overlaps(fl[:, 0], fl[:, 1], stalls)
    flight_t0, flight_t1 = (ts[0], te[-1]) if k else (0.0, 0.0)
    in_flight = stalls[(stalls[:, 1] > flight_t0) & (stalls[:, 0] < flight_t1)]
    clean = ~stalled
    freeze = in_flight[:, 1] - in_flight[:, 0]
    stats: dict[str, Any] = {
        "n": n, "ticks": result.ticks, "missed": result.missed_ticks,
        "core": pct(np.array(r.core_times[:k])), "tick": pct(np.array(r.tick_times[:k])),
        "decode": pct(np.array(r.decode[1:k])), "latency": pct(np.array(r.latencies)),
        "react": pct(te - newest), "spread": pct(newest - oldest),
        "groups": pct(np.array(r.group_counts[:k]) * 1e-3),  # a count, not ms (pct scales 1e3)
        "floor": pct(fl[:, 1] - fl[:, 0]),
        "whole": pct(np.array(r.tick_times[1:k]) + np.array(r.decode[1:k])),
        "clean": {
            "core": pct(np.array(r.core_times[:k])[clean]), "tick": pct(np.array(r.tick_times[:k])[clean]),
            "decode": pct(np.array(r.decode[:k])[clean][1:]),
            "latency": pct(lat[clean].ravel() if lat is not None else []),
            "react": pct((te - newest)[clean]), "spread": pct((newest - oldest)[clean]),
            "floor": pct((fl[:, 1] - fl[:, 0])[~fl_stalled]),
            "whole": pct((np.array(r.tick_times[1:k]) + np.array(r.decode[1:k]))[clean[1:]]),
        },
        "stalled_ticks": int(stalled.sum()),
        "stalls": {"count": len(in_flight), "total_ms": float(freeze.sum() * 1e3),
                   "max_ms": float(freeze.max() * 1e3) if len(in_flight) else 0.0},
        "mock": mock_final, "violations": result.metrics["violations"], "rate": rate,
        # CPU s of this process (the ground station; sink and probe are children not waited
        # for here) over the whole run, start-up included: a share of one core per wall s
        "gcs_cpu_s": (cpu1.user - cpu0.user) + (cpu1.system - cpu0.system),
        "wall_s": cpu1.elapsed - cpu0.elapsed,
        "grid_shift_ms": float(getattr(runner, "_phase", 0.0) * 1e3),
        "raw": {"tick_start": ts, "tick_end": te, "oldest": oldest, "latency": lat, "stalls": stalls,
                "stalled": stalled},
    }
    if prof is not None:
        s = io.StringIO()
        st = pstats.Stats(prof, stream=s)
        st.sort_stats("tottime").print_stats(25)
        st.sort_stats("cumulative").print_stats(r"runner.py|law.py|frames.py|link.py", 30)
        stats["profile"] = s.getvalue()
    return stats


def table(rows: list[dict[str, Any]], args: argparse.Namespace) -> str:
    from gcs_ptpf.core.jit import backend

    head = (f"Machine: {machine()}; {datetime.date.today().isoformat()}; Python {platform.python_version()}; "
            f"control core {backend(6)}; mock in a child process at {args.speedup:g}x; "
            f"{args.duration:g} s of mission at {args.rate:g} Hz per N; two-way .tlog "
            f"{'off' if args.no_tlog else 'recorded (as gcs-ptpf run does)'}; "
            f"floor every {FLOOR_EVERY} ticks. "
            + (f"Runner: {args.baseline}. " if args.baseline else "")
            + "Milliseconds, p50 / p99; in brackets the same over the ticks clear of a machine freeze.\n\n")
    cols = ("| N | ticks (missed) | freezes in flight (ticks hit) | (a) core | (b) tick "
            "| (b') decode per tick | (c) latency | (c') react | spread | groups | (d) floor | (b)/(d) "
            "| (b+b')/(d) |\n"
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    for r in rows:
        c = r["clean"]

        def f(k: str, r: dict[str, Any] = r, c: dict[str, Any] = c) -> str:
            return f"{r[k]['p50']:.2f} / {r[k]['p99']:.2f} ({c[k]['p50']:.2f} / {c[k]['p99']:.2f})"

        def ratio(k: str, r: dict[str, Any] = r, c: dict[str, Any] = c) -> str:
            return (f"{r[k]['p50'] / r['floor']['p50']:.2f} / {r[k]['p99'] / r['floor']['p99']:.2f} "
                    f"({c[k]['p50'] / c['floor']['p50']:.2f} / {c[k]['p99'] / c['floor']['p99']:.2f})")

        st = r["stalls"]
        lines.append(f"| {r['n']} | {r['ticks']} ({r['missed']}) | {st['count']}, max {st['max_ms']:.0f} ms "
                     f"({r['stalled_ticks']}) | {f('core')} | {f('tick')} | {f('decode')} | {f('latency')} "
                     f"| {f('react')} | {f('spread')} | {r['groups']['p50']:.0f} / {r['groups']['p99']:.0f} "
                     f"| {f('floor')} | {ratio('tick')} | {ratio('whole')} |")
    return head + cols + "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--counts", default="6,50,200", help="vehicle counts (comma separated)")
    p.add_argument("--duration", type=float, default=12.0, help="mission seconds per count")
    p.add_argument("--speedup", type=float, default=1.0)
    p.add_argument("--rate", type=float, default=50.0, help="control and telemetry rate, Hz")
    p.add_argument("--physics-rate", type=float, default=None,
                   help="the mock's physics rate, Hz (default the mock's, 1 kHz)")
    p.add_argument("--profile", action="store_true", help="cProfile the ground station (top 25)")
    p.add_argument("--baseline", metavar="RUNNER_PY",
                   help="fly with the LiveRunner of another runner.py (e.g. the previous version, from "
                        "git show) to compare")
    p.add_argument("--no-tlog", action="store_true",
                   help="do not record the two-way .tlog (gcs-ptpf run always records one)")
    args = p.parse_args()
    rows = []
    for n in (int(x) for x in args.counts.split(",")):
        print(f"N = {n} ...", file=sys.stderr, flush=True)
        r = run_one(n, args.duration, args.speedup, args.profile, tlog=not args.no_tlog,
                    baseline=args.baseline, rate=args.rate, physics_rate=args.physics_rate)
        rows.append(r)
        print(f"  mock: {r['mock']}; violations (telemetry) {r['violations']}; tick grid shifted "
              f"{r['grid_shift_ms']:.1f} ms (telemetry phase lock); ground station CPU "
              f"{r['gcs_cpu_s']:.1f} s in {r['wall_s']:.1f} s wall; missed ticks {r['missed']} of "
              f"{r['ticks'] + r['missed']} ({100 * r['missed'] / max(1, r['ticks'] + r['missed']):.1f} %); "
              f"load {os.getloadavg()[0]:.1f}", file=sys.stderr)
        if "profile" in r:
            print(r["profile"], file=sys.stderr)
    print(table(rows, args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
