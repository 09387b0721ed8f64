"""Benchmark: messages per second read from a .tlog, pymavlink's parser against ours.

Synthesises a 1-hour, 6-vehicle, 50 Hz swarm log (LOCAL_POSITION_NED and heartbeats from each
vehicle, SET_POSITION_TARGET_LOCAL_NED and a heartbeat from the GCS: about 2.2 million messages,
131 MB) into a temporary directory, then times

- ours (``read_tlog``: scan, CRC, decode of the hot types) on the whole file;
- ours and pymavlink (``mavutil.mavlink_connection(...).recv_msg()`` until exhausted) on the
  same leading part of that file (pymavlink takes about half a minute per 2 million messages;
  ``--pymavlink-messages 0`` runs it on the whole file);
- both on the real flight log in ``tests/data``.

Every message type of the synthetic log is one the bridge needs, so "messages/s" is "messages of
the types we need per second". Run: ``.venv/bin/python benchmarks/bench_tlog.py``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import machine  # benchmarks/machine.py (scripts run from this folder)

from gcs_ptpf.tlog import read_tlog
from gcs_ptpf.tlog.synth import synthesise_swarm_log

REAL_LOG = Path(__file__).parents[1] / "tests" / "data" / "real_arducopter_flight.tlog"


def time_ours(path: Path, repeat: int) -> tuple[int, float]:
    best = float("inf")
    n = 0
    for _ in range(repeat):
        t = time.perf_counter()
        log = read_tlog(path)
        best = min(best, time.perf_counter() - t)
        n = len(log)
    return n, best


def time_pymavlink(path: Path) -> tuple[int, int, float]:
    from pymavlink import mavutil

    t = time.perf_counter()
    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    n = bad = 0
    while (msg := conn.recv_msg()) is not None:
        if msg.get_type() == "BAD_DATA":
            bad += 1
        else:
            n += 1
    elapsed = time.perf_counter() - t
    conn.close()
    return n, bad, elapsed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=6)
    ap.add_argument("--duration", type=float, default=3600.0, help="seconds of flight")
    ap.add_argument("--rate", type=float, default=50.0, help="position and setpoint rate, Hz")
    ap.add_argument(
        "--pymavlink-messages",
        type=int,
        default=500_000,
        help="messages of the synthetic log given to both parsers (0: all)",
    )
    ap.add_argument("--repeat", type=int, default=3, help="our reader: best of N runs")
    ap.add_argument("--keep", type=Path, default=None, help="also keep the synthetic log here")
    args = ap.parse_args(argv)

    rows: list[tuple[str, str, int, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "swarm.tlog"
        t = time.perf_counter()
        info = synthesise_swarm_log(
            path, vehicles=args.vehicles, duration_s=args.duration, rate_hz=args.rate
        )
        synth_s = time.perf_counter() - t
        print(
            f"synthesised {info.records:,} messages ({info.bytes / 1e6:.0f} MB) in {synth_s:.1f} s",
            file=sys.stderr,
        )
        if args.keep:
            args.keep.write_bytes(path.read_bytes())

        n, s = time_ours(path, args.repeat)
        assert n == info.records, (n, info.records)
        full = f"synthetic {args.vehicles} x {args.duration:g} s x {args.rate:g} Hz"
        rows.append((full, "gcs_ptpf.tlog", n, s))

        subset = path
        label = full
        if 0 < args.pymavlink_messages < info.records:
            log = read_tlog(path)
            end = int(log.frames.end[args.pymavlink_messages - 1])
            subset = Path(tmp) / "subset.tlog"
            subset.write_bytes(path.read_bytes()[:end])
            label = f"first {args.pymavlink_messages:,} messages of it"
            n, s = time_ours(subset, args.repeat)
            rows.append((label, "gcs_ptpf.tlog", n, s))
        n, bad, s = time_pymavlink(subset)
        assert bad == 0, "pymavlink rejected packets of the synthetic log"
        rows.append((label, "pymavlink mavutil", n, s))

    if REAL_LOG.exists():
        n, s = time_ours(REAL_LOG, args.repeat)
        rows.append(("real ArduCopter log (tests/data)", "gcs_ptpf.tlog", n, s))
        n, _, s = time_pymavlink(REAL_LOG)
        rows.append(("real ArduCopter log (tests/data)", "pymavlink mavutil", n, s))

    import pymavlink

    print(f"\nmachine: {machine()}; date: {dt.date.today().isoformat()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, "
        f"pymavlink {getattr(pymavlink, '__version__', '?')}\n"
    )
    print("| file | parser | messages | seconds | messages/s |")
    print("| --- | --- | ---: | ---: | ---: |")
    for file, parser, n, s in rows:
        print(f"| {file} | {parser} | {n:,} | {s:.2f} | {n / s:,.0f} |")
    ours = rows[0][2] / rows[0][3]
    print(f"\ntarget >= 200,000 messages/s for our reader: {'met' if ours >= 2e5 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
