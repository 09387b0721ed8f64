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
"""

from __future__ import annotations

import argparse
import datetime
import socket
import tempfile
import time
from pathlib import Path

from machine import machine  # benchmarks/machine.py (scripts run from this folder)

from gcs_ptpf.mavlink.link import MASK_ACCEL_ONLY, VehicleLink  # selects MAVLink 2 first
from gcs_ptpf.tlog.writer import TlogWriter
from sitl_mock.links import free_port_base


def measure(n: int, ticks: int, fast: bool, writer: TlogWriter) -> tuple[float, float]:
    """(receive, send) in us per vehicle per tick."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mav

    base = free_port_base(n)
    links = [VehicleLink(i, f"udpin:127.0.0.1:{base + i}", i + 1, recorder=writer.write) for i in range(n)]
    if not fast:
        for link in links:
            link._handle_datagram = link._parse  # type: ignore[method-assign]
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicles = [mav.MAVLink(None, srcSystem=i + 1, srcComponent=1) for i in range(n)]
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
            t0 = time.perf_counter()
            for link in links:
                link.poll()
            rx_time += time.perf_counter() - t0
            t0 = time.perf_counter()
            if fast:
                for link in links:
                    link.send_accel_setpoint(20 * k, (0.1, -0.2, 0.3))
            else:
                for i, c in enumerate(ref):
                    c.mav.set_position_target_local_ned_send(20 * k, i + 1, 1, 1, MASK_ACCEL_ONLY, 0.0, 0.0,
                                                             0.0, 0.0, 0.0, 0.0, 0.1, -0.2, 0.3, 0.0, 0.0)
            tx_time += time.perf_counter() - t0
        assert all(link.counters.local_positions == ticks for link in links)
    finally:
        tx.close()
        for link in links:
            link.close()
        for c in ref:
            c.close()
    per = 1e6 / (ticks * n)
    return rx_time * per, tx_time * per


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--ticks", type=int, default=300)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp, TlogWriter(Path(tmp) / "bench.tlog") as writer:
        ours = measure(args.count, args.ticks, True, writer)
        theirs = measure(args.count, args.ticks, False, writer)
    print(f"Machine: {machine()}; {datetime.date.today().isoformat()}; N = {args.count}, "
          f"{args.ticks} ticks, 2 frames in and 1 setpoint out per vehicle and tick, .tlog recorded.\n")
    print("| us per vehicle and tick | fast path | pymavlink | ratio |")
    print("|---|---:|---:|---:|")
    print(f"| receive (poll) | {ours[0]:.1f} | {theirs[0]:.1f} | {theirs[0] / ours[0]:.2f} |")
    print(f"| send one setpoint | {ours[1]:.1f} | {theirs[1]:.1f} | {theirs[1] / ours[1]:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
