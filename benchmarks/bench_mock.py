"""How many mock vehicles one ``sitl_mock`` process serves in real time.

The mock runs in its own process (one thread: network + physics), exactly as ``sitl-mock``
does; a load generator in this process plays the ground station for every vehicle: one UDP
socket per vehicle bound to its send port (like ``udpin``), counting the telemetry it receives
and streaming acceleration setpoints to every vehicle's listen port, after arming each vehicle
and switching it to OFFBOARD, so the mock runs its full per-setpoint path and flies all of them.

A vehicle count passes when, over the measurement window, the mock's simulated clock kept up
with the wall clock (no slip, i.e. never 0.5 s behind, and 99 % of loop iterations less than
20 ms behind; the real-time factor and the maximum lag are reported), the ground station
received >= 99 % of the LOCAL_POSITION_NED the mock should have sent in its window (counted by
their time_boot_ms, so the generator's own scheduling does not count against the mock), and the
mock accepted >= 97 % of the setpoints sent. Not a test: timings depend on the machine (two
shared cores here; the load generator uses the second one). Usage::

    .venv/bin/python benchmarks/bench_mock.py                 # both configurations, sweep N
    .venv/bin/python benchmarks/bench_mock.py --config A --counts 50,100,150
    .venv/bin/python benchmarks/bench_mock.py --quick         # shorter windows
    .venv/bin/python benchmarks/bench_mock.py --config C --counts 250,500,1000   # 10 Hz at 1 kHz
    BENCH_MOCK_PATH=/some/old/tree .venv/bin/python benchmarks/bench_mock.py ...  # another mock
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import math
import multiprocessing as mp
import os
import resource
import selectors
import socket
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from machine import machine  # benchmarks/machine.py (scripts run from this folder)

# BENCH_MOCK_PATH: a directory holding another sitl_mock package to measure (before/after ratios
# in one session); the child process inherits it.
sys.path.insert(0, os.environ.get("BENCH_MOCK_PATH") or str(Path(__file__).resolve().parents[1]))

from sitl_mock import telemetry as tm
from sitl_mock import wire
from sitl_mock.links import free_port_base


@dataclass(frozen=True)
class Config:
    name: str
    physics_rate: float
    telemetry_rate: float  # LOCAL_POSITION_NED
    setpoint_rate: float
    streams: str  # "default" (all streams at their default rates) or "lean"


CONFIGS = {
    "A": Config("A: 1 kHz physics, 50 Hz LPN, 50 Hz setpoints", 1000.0, 50.0, 50.0, "default"),
    "B": Config("B: 250 Hz physics, 10 Hz LPN, 10 Hz setpoints", 250.0, 10.0, 10.0, "default"),
    "B50": Config("B50: 250 Hz physics, 10 Hz LPN, 50 Hz setpoints", 250.0, 10.0, 50.0,
                  "default"),
    "C": Config("C: 1 kHz physics, 10 Hz LPN, 10 Hz setpoints", 1000.0, 10.0, 10.0, "default"),
}
#: 99th percentile of the loop's lag behind real time. The maximum is reported, not judged:
#: on a shared machine the scheduler stalls any process now and then.
P99_LAG_OK = 0.02  # s
LEAN = {  # only what a formation GCS needs besides LOCAL_POSITION_NED
    tm.SYS_STATUS: 0.0, tm.GPS_RAW_INT: 0.0, tm.ATTITUDE: 0.0, tm.GLOBAL_POSITION_INT: 0.0,
    tm.POSITION_TARGET_LOCAL_NED: 0.0, tm.GPS_GLOBAL_ORIGIN: 0.0, tm.HOME_POSITION: 0.0,
}


def mock_process(n: int, cfg: Config, listen: int, send: int, warmup: float, window: float,
                 q: mp.Queue) -> None:
    """Child: run the swarm in real time; report clock and CPU over the window."""
    from sitl_mock import MockSwarm

    swarm = MockSwarm(
        n, base_listen_port=listen, base_send_port=send, physics_rate=cfg.physics_rate,
        telemetry_rate=cfg.telemetry_rate, stream_rates=LEAN if cfg.streams == "lean" else None,
        speedup=1.0,
    )
    marks: dict[str, tuple[float, float, float, int]] = {}
    lags: list[float] = []
    t_start = time.perf_counter()

    def accepted() -> int:
        return sum(v.counters.setpoints.get("accepted", 0) for v in swarm.vehicles)

    def until() -> bool:
        now = time.perf_counter()
        if "w0" not in marks and now - t_start >= warmup:
            marks["w0"] = (now, swarm.sim_time, time.process_time(), accepted())
            q.put(("window", swarm.sim_time))
            swarm.max_lag = 0.0
            swarm.slips = 0
        if "w0" in marks:
            lags.append(swarm.lag)
        if "w0" in marks and now - marks["w0"][0] >= window:
            marks["w1"] = (now, swarm.sim_time, time.process_time(), accepted())
            return True
        return False

    q.put("ready")
    swarm.run_forever(until, freeze_gc=True)
    w0, w1 = marks["w0"], marks["w1"]
    q.put(("window_end", w1[1]))
    acc = w1[3] - w0[3]
    armed = sum(v.armed for v in swarm.vehicles)
    offboard = sum(v.mode == "OFFBOARD" for v in swarm.vehicles)
    tx = sum(c.tx_messages for c in swarm.counters)
    lags.sort()
    p99 = lags[int(0.99 * (len(lags) - 1))] if lags else math.inf
    q.put({
        "wall": w1[0] - w0[0], "sim": w1[1] - w0[1], "cpu": w1[2] - w0[2],
        "sim0": w0[1], "sim1": w1[1],
        "max_lag": swarm.max_lag, "p99_lag": p99, "slips": swarm.slips, "accepted": acc,
        "armed": armed,
        "offboard": offboard, "tx": tx, "sim_total": swarm.sim_time,
    })
    swarm.close()


class LoadGenerator:
    """The ground-station side: N udpin sockets, telemetry counting, setpoint streaming."""

    def __init__(self, n: int, listen: int, send: int) -> None:
        self.n = n
        self.sel = selectors.DefaultSelector()
        self.socks = []
        self.dest = [("127.0.0.1", listen + i) for i in range(n)]
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
            s.bind(("127.0.0.1", send + i))
            s.setblocking(False)
            self.socks.append(s)
            self.sel.register(s, selectors.EVENT_READ, i)
        self.framer = wire.Framer(255, 190)
        self.lpn_ms: list[int] = []  # time_boot_ms of every LOCAL_POSITION_NED received

    def poll(self, timeout: float) -> None:
        for key, _ in self.sel.select(timeout):
            s = key.fileobj
            while True:
                try:
                    data = s.recv(2048)
                except BlockingIOError:
                    break
                if len(data) > 12 and data[0] == 0xFD and data[7] == 32 and not data[8]:
                    # time_boot_ms: the mock's own clock, so the count is the mock's, whatever
                    # this process's scheduling (payload bytes 0..3; MAVLink 2 may truncate)
                    plen = data[1]
                    self.lpn_ms.append(int.from_bytes(data[10 : 10 + min(plen, 4)], "little"))

    def send_all(self, frame_for: callable) -> None:
        for i, s in enumerate(self.socks):
            with contextlib.suppress(OSError):  # a full socket buffer drops, as UDP does
                s.sendto(frame_for(i), self.dest[i])

    def command(self, i: int, cmd: int, *p: float) -> bytes:
        params = list(p) + [0.0] * (7 - len(p))
        msg = self.framer.mav.command_long_encode(1 + i % 255, 1, cmd, 0, *params)
        return self.framer.encode(msg)

    def setpoint(self, i: int, a: tuple[float, float, float]) -> bytes:
        return self.framer.frame(wire.SET_POSITION_TARGET_LOCAL_NED, 0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                 0.0, a[0], a[1], a[2], 0.0, 0.0, 3135, 1 + i % 255, 1, 1)

    def close(self) -> None:
        for s in self.socks:
            s.close()
        self.sel.close()


def accel_at(t: float) -> tuple[float, float, float]:
    """Climb to 2 m (up 1 s, down 1 s), then circle gently: every vehicle keeps moving."""
    if t < 1.0:
        return (0.0, 0.0, -2.0)
    if t < 2.0:
        return (0.0, 0.0, 2.0)
    return (0.3 * math.sin(t), 0.3 * math.cos(t), 0.0)


def run_one(n: int, cfg: Config, warmup: float, window: float) -> dict:
    listen = free_port_base(n)
    send = free_port_base(n, avoid=set(range(listen, listen + n)))
    ctx = mp.get_context("spawn")
    q: mp.Queue = ctx.Queue()
    gen = LoadGenerator(n, listen, send)
    proc = ctx.Process(target=mock_process, args=(n, cfg, listen, send, warmup, window, q))
    proc.start()
    assert q.get(timeout=120) == "ready"
    t0 = time.perf_counter()
    period = 1.0 / cfg.setpoint_rate
    next_sp = t0
    phase = "stream"
    flight_t0 = None
    sent_in_window = 0
    window_start = t0 + warmup
    window_end = window_start + window
    result = None
    while True:
        now = time.perf_counter()
        if now >= next_sp:
            if phase == "stream" and now - t0 > 0.5:
                gen.send_all(lambda i: gen.command(i, 400, 1))
                gen.send_all(lambda i: gen.command(i, 176, 1, 6))
                phase = "fly"
                flight_t0 = now
            a = accel_at(now - flight_t0) if flight_t0 is not None else (0.0, 0.0, 0.0)
            gen.send_all(lambda i, a=a: gen.setpoint(i, a))
            if window_start <= now < window_end:
                sent_in_window += n  # (the generator's own window: a few ms off the mock's)
            next_sp += period
            if next_sp < now - 0.5:  # the generator itself fell behind: do not burst
                next_sp = now + period
        gen.poll(max(0.0, min(next_sp - time.perf_counter(), 0.01)))
        if now > window_end + 0.2:
            try:
                item = q.get(timeout=0.01)
            except Exception:
                if now > window_end + 60:
                    break
                continue
            if isinstance(item, dict):
                result = item
                break
    proc.join(timeout=30)
    if proc.is_alive():
        proc.kill()
    gen.close()
    if result is None:
        return {"n": n, "ok": False, "error": "mock did not report"}
    r = dict(result)
    lo, hi = round(r["sim0"] * 1000) + 100, round(r["sim1"] * 1000) - 100
    got = sum(1 for ms in gen.lpn_ms if lo <= ms < hi)
    expected_lpn = n * cfg.telemetry_rate * (hi - lo) / 1000.0
    r.update(
        n=n,
        rt=r["sim"] / r["wall"],
        cpu_frac=r["cpu"] / r["wall"],
        lpn_frac=got / expected_lpn,
        sp_sent=sent_in_window,
    )
    # setpoints accepted by the mock in its window vs sent in the generator's window (the two
    # windows are a few ms apart: a ratio within a fraction of a percent of 1 is full service)
    r["sp_frac"] = r["accepted"] / max(1, sent_in_window)
    r["ok"] = (r["slips"] == 0 and r["p99_lag"] < P99_LAG_OK and r["lpn_frac"] >= 0.99
               and r["sp_frac"] >= 0.97 and r["armed"] == n and r["offboard"] == n)
    return r


def cpu_per_sim_second(n: int, cfg: Config, seconds: float = 3.0) -> dict:
    """The mock's CPU per simulated second, measured without the wall clock: the swarm runs in
    this process, synchronously (``MockSwarm.advance``), fed the same setpoint stream over
    loopback UDP between advances, its telemetry received and dropped by one socket per
    vehicle. Only the mock's own ``advance`` calls are timed (``time.process_time``), so the
    figure is what one core must give the mock for real time (< 100 %: it can), and a loaded
    machine changes it much less than the real-time run's pass/fail (CPU time, not a deadline;
    cache and hyper-thread contention still count)."""
    from sitl_mock import MockSwarm

    swarm = MockSwarm(n, physics_rate=cfg.physics_rate, telemetry_rate=cfg.telemetry_rate,
                      stream_rates=LEAN if cfg.streams == "lean" else None)
    # the swarm's free port ranges are contiguous (sitl_mock.links.free_port_base)
    gen = LoadGenerator(n, swarm.listen_port(0), swarm.send_port(0))
    feed = gen.send_all
    try:
        feed(lambda i: gen.setpoint(i, (0.0, 0.0, 0.0)))
        swarm.advance(0.1)
        feed(lambda i: gen.command(i, 400, 1))
        swarm.advance(0.02)
        feed(lambda i: gen.command(i, 176, 1, 6))
        swarm.advance(0.02)
        dt = 1.0 / cfg.setpoint_rate
        cpu = 0.0
        k0 = round(0.5 / dt)  # half a second of warm-up, then the measured window
        for k in range(k0 + round(seconds / dt)):
            a = accel_at(k * dt)
            feed(lambda i, a=a: gen.setpoint(i, a))
            c0 = time.process_time()
            swarm.advance(dt)
            if k >= k0:
                cpu += time.process_time() - c0
            gen.poll(0.0)
        accepted = sum(v.counters.setpoints.get("accepted", 0) for v in swarm.vehicles)
        return {"n": n, "cpu_frac": cpu / seconds, "offboard":
                sum(v.mode == "OFFBOARD" for v in swarm.vehicles), "accepted": accepted}
    finally:
        gen.close()
        swarm.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", action="append", choices=sorted(CONFIGS),
                   help="configurations to run (default A and B)")
    p.add_argument("--counts", help="comma-separated vehicle counts (default: a sweep)")
    p.add_argument("--lean", action="store_true",
                   help="LOCAL_POSITION_NED + HEARTBEAT + EXTENDED_SYS_STATE only")
    p.add_argument("--quick", action="store_true", help="3 s warm-up, 6 s window")
    p.add_argument("--cpu", action="store_true",
                   help="instead: the mock's CPU per simulated second, in this process, no "
                        "wall clock (see cpu_per_sim_second)")
    args = p.parse_args(argv)
    _soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    if args.cpu:
        return cpu_main(args)
    warmup, window = (3.0, 6.0) if args.quick else (4.0, 10.0)
    sweeps = {"A": [25, 50, 100, 200, 300, 400, 500], "B": [250, 500, 1000, 1500, 2000, 2500],
              "B50": [100, 250, 500, 750, 1000], "C": [250, 500, 1000]}
    print(f"# sitl_mock benchmark, {datetime.date.today().isoformat()}")
    print(f"# machine: {machine()}")
    import sitl_mock

    print(f"# sitl_mock: {Path(sitl_mock.__file__).parent}; load average at start "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"# window {window:.0f} s after {warmup:.0f} s warm-up; streams: "
          f"{'lean' if args.lean else 'default rates (HEARTBEAT, SYS_STATUS, EXTENDED_SYS_STATE,'}"
          f"{'' if args.lean else ' GPS_RAW_INT 1 Hz; ATTITUDE 10 Hz; GLOBAL_POSITION_INT,'}"
          f"{'' if args.lean else ' POSITION_TARGET_LOCAL_NED 5 Hz; HOME 0.5 Hz; ORIGIN 0.2 Hz)'}")
    print("| config | vehicles | real-time factor | lag p99 / max ms | mock CPU | LPN received "
          "| setpoints accepted | msgs out/s | result |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for key in args.config or ["A", "B"]:
        cfg = CONFIGS[key]
        if args.lean:
            cfg = Config(cfg.name + " (lean streams)", cfg.physics_rate, cfg.telemetry_rate,
                         cfg.setpoint_rate, "lean")
        counts = ([int(c) for c in args.counts.split(",")] if args.counts else sweeps[key])
        best = 0
        for n in counts:
            r = run_one(n, cfg, warmup, window)
            if "error" in r:
                print(f"| {key} | {n} | - | - | - | - | - | - | {r['error']} |", flush=True)
                break
            print(f"| {key} | {n} | {r['rt']:.3f} | "
                  f"{r['p99_lag'] * 1e3:.1f} / {r['max_lag'] * 1e3:.0f} | "
                  f"{r['cpu_frac'] * 100:.0f} % | {r['lpn_frac'] * 100:.1f} % | "
                  f"{r['sp_frac'] * 100:.1f} % | {r['tx'] / r['sim_total']:.0f} | "
                  f"{'real time' if r['ok'] else 'falls behind'} |", flush=True)
            if r["ok"]:
                best = n
            elif not args.counts:
                break
        print(f"# {cfg.name}: largest count served in real time: {best}; load average now "
              f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    return 0


def cpu_main(args: argparse.Namespace) -> int:
    import sitl_mock

    print(f"# sitl_mock CPU per simulated second, {datetime.date.today().isoformat()}, "
          f"machine: {machine()}")
    print(f"# sitl_mock: {Path(sitl_mock.__file__).parent}")
    print("| config | vehicles | mock CPU per simulated s (one core) | offboard | load average |")
    print("|---|---:|---:|---:|---|")
    for key in args.config or ["A", "C"]:
        cfg = CONFIGS[key]
        counts = [int(c) for c in args.counts.split(",")] if args.counts else [250, 500, 1000]
        for n in counts:
            r = cpu_per_sim_second(n, cfg, 2.0 if args.quick else 3.0)
            load = " ".join(f"{x:.1f}" for x in os.getloadavg())
            print(f"| {key} | {n} | {r['cpu_frac'] * 100:.0f} % | {r['offboard']} | {load} |",
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
