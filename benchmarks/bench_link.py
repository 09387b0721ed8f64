"""One tick's MAVLink work per vehicle: receive and send, the fast path against pymavlink's.

N real :class:`~gcs_ptpf.mavlink.link.VehicleLink` objects (``udpin`` on loopback, a .tlog
recorder attached as in ``gcs-ptpf run``) each receive a LOCAL_POSITION_NED and an ATTITUDE per
tick from a sender socket, and each send one acceleration setpoint. Measured in the same run:

- receive: ``VehicleLink.poll`` of every link with the datagram fast path, and with every
  datagram parsed by pymavlink (the link's ``_handle_datagram`` replaced by ``_parse``);
- send: ``send_accel_setpoint`` (``wire.pack_accel_setpoint`` + sendto) and bare pymavlink
  ``set_position_target_local_ned_send`` on an equivalent connection (ours records the .tlog,
  the bare one does not).

Not a test: timings depend on the machine. Usage::

    .venv/bin/python benchmarks/bench_link.py            # N = 50, 300 ticks
    .venv/bin/python benchmarks/bench_link.py --count 200 --ticks 500
    .venv/bin/python benchmarks/bench_link.py --baseline /tmp/old_link.py --repeat 3
        # + another link.py's VehicleLink (e.g. from git show), alternated with ours in one run
    .venv/bin/python benchmarks/bench_link.py --wake --count 200
        # the live loop's selector path: drain each ready link vs one read per wake-up

Times are this process's CPU time (robust to other jobs on the machine; the kernel's work in
the system calls included).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from machine import machine  # benchmarks/machine.py (scripts run from this folder)

from gcs_ptpf.mavlink.link import MASK_ACCEL_ONLY, VehicleLink  # selects MAVLink 2 first
from gcs_ptpf.tlog.writer import TlogWriter
from sitl_mock.links import free_port_base

#: this process's CPU time: on a loaded machine wall time counts the other jobs' turns too
CLOCK = time.process_time


def load_link(path: str) -> Any:
    """VehicleLink from another copy of link.py (a baseline)."""
    spec = importlib.util.spec_from_file_location("baseline_link", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod.VehicleLink


def _pymavlink_only(link: Any) -> Any:
    """A datagram handler that gives pymavlink every byte (a cut tail dropped, as UDP must)."""
    def handle(data: bytes) -> tuple[int, bool]:
        got = link._parse(data)
        link._drop_partial()
        return got  # type: ignore[no-any-return]
    return handle


def measure(n: int, ticks: int, fast: bool, writer: TlogWriter, link_class: Any = VehicleLink
            ) -> tuple[float, float]:
    """(receive, send) in us per vehicle per tick."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mav

    base = free_port_base(n)
    links = [link_class(i, f"udpin:127.0.0.1:{base + i}", 1 + i % 255, recorder=writer.write)
             for i in range(n)]
    if not fast:
        for link in links:
            link._handle_datagram = _pymavlink_only(link)  # type: ignore[method-assign]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicles = [mav.MAVLink(None, srcSystem=1 + i % 255, srcComponent=1) for i in range(n)]
    ref = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{base + i}", source_system=255,
                                      source_component=190) for i in range(n)] if not fast else []
    rx_time = tx_time = 0.0
    try:
        for k in range(ticks):
            for i, v in enumerate(vehicles):
                tx.sendto(bytes(v.local_position_ned_encode(20 * k, 1.0, 2.0, -3.0, 0.5, 0.1, 0.2).pack(v)),
                          ("127.0.0.1", base + i))
                tx.sendto(bytes(v.attitude_encode(20 * k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v)),
                          ("127.0.0.1", base + i))
            time.sleep(0.002)  # the datagrams are in the sockets' queues
            t0 = CLOCK()
            for link in links:
                link.poll()
            rx_time += CLOCK() - t0
            t0 = CLOCK()
            if fast:
                for link in links:
                    link.send_accel_setpoint(20 * k, (0.1, -0.2, 0.3))
            else:
                for i, c in enumerate(ref):
                    c.mav.set_position_target_local_ned_send(20 * k, 1 + i % 255, 1, 1, MASK_ACCEL_ONLY,
                                                             0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3,
                                                             0.0, 0.0)
            tx_time += CLOCK() - t0
        assert all(link.counters.local_positions == ticks for link in links)
    finally:
        tx.close()
        for link in links:
            link.close()
        for c in ref:
            c.close()
    per = 1e6 / (ticks * n)
    return rx_time * per, tx_time * per


def measure_wake(n: int, ticks: int, per_tick: int, one: bool) -> float:
    """The live loop's receive path (``LiveRunner.pump``): a level-triggered selector over N
    udpin links, each ready link polled until empty (``poll()``) or once per wake-up
    (``poll(1)``, the link coming back at the next select while it has more); ``per_tick``
    datagrams (LOCAL_POSITION_NED + ATTITUDE each) per vehicle and tick. CPU us per vehicle
    and tick."""
    import selectors

    from pymavlink.dialects.v20 import ardupilotmega as mav

    links = [VehicleLink(i, "udpin:127.0.0.1:0", 1, recorder=lambda b: None) for i in range(n)]
    sel = selectors.DefaultSelector()
    for link in links:
        link.on_local = lambda link, s: None
        sel.register(link.fileno(), selectors.EVENT_READ, link)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    v = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    dg = (bytes(v.local_position_ned_encode(1, 1.0, 2.0, -3.0, 0.5, 0.1, 0.2).pack(v))
          + bytes(v.attitude_encode(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v)))
    addrs = [link.transport.local_address for link in links]  # type: ignore[attr-defined]
    total = 0.0
    received = 0
    try:
        for _ in range(ticks):
            for a in addrs:
                for _ in range(per_tick):
                    tx.sendto(dg, a)
            time.sleep(0.003)
            t0 = CLOCK()
            got = 0
            while ready := sel.select(0):
                for key, _ in ready:
                    got += key.data.poll(1) if one else key.data.poll()
            total += CLOCK() - t0
            received += got
        # loopback delivery can lag under load: what is late arrives in a later tick, or now
        deadline = time.monotonic() + 2.0
        while received < 2 * n * per_tick * ticks and time.monotonic() < deadline:
            for key, _ in sel.select(0.05):
                received += key.data.poll()
        # >=: a port picked by the system may still get datagrams meant for its last owner
        assert received >= 2 * n * per_tick * ticks, received
    finally:
        tx.close()
        sel.close()
        for link in links:
            link.close()
    return total / (ticks * n) * 1e6


def main_wake(args: argparse.Namespace) -> int:
    rows = []
    for per in (1, 2):
        got: dict[bool, list[float]] = {False: [], True: []}
        for _ in range(args.repeat):
            for one in (False, True):
                got[one].append(measure_wake(args.count, args.ticks, per, one))
        rows.append((per, statistics.median(got[False]), statistics.median(got[True])))
    print(f"Machine: {machine()}; {datetime.date.today().isoformat()}; N = {args.count}, {args.ticks} "
          f"ticks; CPU time, median of {args.repeat} alternated run(s); load {os.getloadavg()[0]:.1f}.\n")
    print("| datagrams per vehicle and tick | drain: poll() | one read per wake: poll(1) | ratio |")
    print("|---:|---:|---:|---:|")
    for per, drain, one in rows:
        print(f"| {per} | {drain:.1f} | {one:.1f} | {drain / one:.2f} |")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--ticks", type=int, default=300)
    p.add_argument("--baseline", metavar="LINK_PY", help="also measure this link.py's VehicleLink")
    p.add_argument("--repeat", type=int, default=1, help="runs of each, alternated (median shown)")
    p.add_argument("--wake", action="store_true", help="the selector path: drain vs one read per wake")
    args = p.parse_args()
    if args.wake:
        return main_wake(args)
    kinds: dict[str, tuple[bool, Any]] = {"fast path": (True, VehicleLink), "pymavlink": (False, VehicleLink)}
    if args.baseline:
        kinds["baseline fast path"] = (True, load_link(args.baseline))
    got: dict[str, list[tuple[float, float]]] = {k: [] for k in kinds}
    with tempfile.TemporaryDirectory() as tmp, TlogWriter(Path(tmp) / "bench.tlog") as writer:
        for _ in range(args.repeat):
            for name, (fast, cls) in kinds.items():
                got[name].append(measure(args.count, args.ticks, fast, writer, cls))
    med = {k: (statistics.median(r for r, _ in v), statistics.median(s for _, s in v))
           for k, v in got.items()}
    print(f"Machine: {machine()}; {datetime.date.today().isoformat()}; N = {args.count}, "
          f"{args.ticks} ticks, 2 frames in and 1 setpoint out per vehicle and tick, .tlog recorded; "
          f"CPU time of the process, median of {args.repeat} alternated run(s); load "
          f"{os.getloadavg()[0]:.1f}.\n")
    names = list(kinds)
    print("| us per vehicle and tick | " + " | ".join(names) + " | pymavlink / fast path |")
    print("|---|" + "---:|" * (len(names) + 1))
    for j, what in enumerate(("receive (poll)", "send one setpoint")):
        cells = " | ".join(f"{med[k][j]:.1f}" for k in names)
        print(f"| {what} | {cells} | {med['pymavlink'][j] / med['fast path'][j]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
