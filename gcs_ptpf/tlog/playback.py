"""``gcs-ptpf playback``: serve a .tlog's telemetry on UDP as if the vehicles were live.

Each vehicle system of the log gets its own endpoint, following PX4 SITL: vehicle ``k`` (in
sysid order) sends from ``HOST:(base_listen + k)`` to ``HOST:(base_send + k)`` (defaults 14580
and 14540, so ``gcs-ptpf run`` and QGroundControl connect as to a SITL swarm). The recorded raw
packets are re-sent unchanged (heartbeats, modes, sequence numbers as recorded), paced by each
vehicle's time axis (``time_boot_ms``, see :mod:`gcs_ptpf.tlog.vehicle`) rather than the bursty
tlog stamps, at ``speed`` times real time. Like PX4, once a ground station sends a datagram to a
vehicle's port, that vehicle's packets go to the sender's address instead.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.cli_types import nonnegative_float, port, positive_float, system_id_list
from gcs_ptpf.errors import UserError
from gcs_ptpf.tlog.reader import TelemetryLog, read_tlog

DEFAULT_BASE_LISTEN_PORT = 14580
DEFAULT_BASE_SEND_PORT = 14540
#: Send everything due within this of now in one go (fewer, larger sleeps).
_BATCH_S = 0.001
#: Longest single sleep, so stop() and incoming datagrams are noticed promptly.
_MAX_SLEEP_S = 0.05


@dataclass
class Endpoint:
    """One vehicle's UDP endpoint."""

    sysid: int
    listen: tuple[str, int]
    send_to: tuple[str, int]
    sent: int = 0


@dataclass(frozen=True)
class Schedule:
    """Every packet to send, in order: vehicle-time (s from the first), endpoint, record."""

    t: NDArray[np.float64]
    endpoint: NDArray[np.int64]
    record: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.t)


def build_schedule(
    log: TelemetryLog,
    systems: Sequence[int],
    start_s: float | None = None,
    end_s: float | None = None,
) -> Schedule:
    """All records sent by ``systems`` on their vehicle time axes, merged and time-ordered.

    ``start_s``/``end_s`` cut the log on the common time axis (seconds since its first record).
    """
    ts, eps, recs = [], [], []
    for k, sysid in enumerate(systems):
        rec, t = log.vehicle(sysid).record_times()
        ts.append(t)
        recs.append(rec)
        eps.append(np.full(len(rec), k, dtype=np.int64))
    t = np.concatenate(ts) if ts else np.zeros(0)
    rec = np.concatenate(recs) if recs else np.zeros(0, np.int64)
    ep = np.concatenate(eps) if eps else np.zeros(0, np.int64)
    keep = np.ones(len(t), dtype=bool)
    if start_s is not None:
        keep &= t >= start_s
    if end_s is not None:
        keep &= t <= end_s
    t, rec, ep = t[keep], rec[keep], ep[keep]
    order = np.lexsort((rec, t))
    t = t[order]
    return Schedule(t - (t[0] if len(t) else 0.0), ep[order], rec[order])


class Playback:
    """Serve a log's telemetry; ``start()``/``stop()`` or use it as a context manager.

    ``listen_ports``/``send_ports`` override the PX4 convention per vehicle (tests use port 0
    to listen on a free port). ``systems`` picks and orders the vehicles (default: every vehicle
    system in the log).
    """

    def __init__(
        self,
        log: str | Path | TelemetryLog,
        *,
        speed: float = 1.0,
        base_listen_port: int = DEFAULT_BASE_LISTEN_PORT,
        base_send_port: int = DEFAULT_BASE_SEND_PORT,
        host: str = "127.0.0.1",
        systems: Sequence[int] | None = None,
        listen_ports: Sequence[int] | None = None,
        send_ports: Sequence[int] | None = None,
        start_s: float | None = None,
        end_s: float | None = None,
        follow_sender: bool = True,
    ) -> None:
        if not speed > 0:
            raise UserError(f"playback speed must be > 0, got {speed}")
        self.log = log if isinstance(log, TelemetryLog) else read_tlog(log)
        chosen = list(systems) if systems is not None else self.log.vehicle_ids
        missing = [s for s in chosen if s not in self.log.systems]
        if missing or not chosen:
            raise UserError(
                f"{self.log.name}: no vehicle system(s) {missing or ''} to play back "
                f"(vehicles: {self.log.vehicle_ids}, systems: {self.log.systems})"
            )
        n = len(chosen)
        lports = (
            list(listen_ports)
            if listen_ports is not None
            else [base_listen_port + k for k in range(n)]
        )
        sports = (
            list(send_ports) if send_ports is not None else [base_send_port + k for k in range(n)]
        )
        if len(lports) != n or len(sports) != n:
            raise UserError(f"need {n} listen and send ports, got {len(lports)} and {len(sports)}")
        self.speed = float(speed)
        self.follow_sender = follow_sender
        self.schedule = build_schedule(self.log, chosen, start_s, end_s)
        self._packets = [self.log.raw(int(r)) for r in self.schedule.record]
        self._sockets: list[socket.socket] = []
        self.endpoints: list[Endpoint] = []
        try:
            for sysid, lp, sp in zip(chosen, lports, sports, strict=True):
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._sockets.append(sock)
                sock.bind((host, lp))
                sock.setblocking(False)
                self.endpoints.append(Endpoint(sysid, sock.getsockname()[:2], (host, sp)))
        except OSError as exc:
            self._close_sockets()
            raise UserError(f"cannot bind playback endpoint on {host}: {exc}") from None
        self._stop = threading.Event()
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    @property
    def duration_s(self) -> float:
        """Wall-clock length of the playback at this speed."""
        return float(self.schedule.t[-1]) / self.speed if len(self.schedule) else 0.0

    @property
    def sent(self) -> int:
        return sum(e.sent for e in self.endpoints)

    def start(self) -> Playback:
        if self._thread is not None:
            raise RuntimeError("playback already started")
        self._thread = threading.Thread(target=self._run, name="tlog-playback", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the log has been played (True) or ``timeout`` passes (False)."""
        return self._done.wait(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._close_sockets()

    def _close_sockets(self) -> None:
        for s in self._sockets:
            with contextlib.suppress(OSError):
                s.close()

    def __enter__(self) -> Playback:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def _poll_senders(self) -> None:
        """Follow whoever talks to a vehicle's port (PX4's UDP behaviour); discard the data."""
        for ep, sock in zip(self.endpoints, self._sockets, strict=True):
            while True:
                try:
                    _, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ICMP port unreachable surfaced on Linux
                    break
                if self.follow_sender:
                    ep.send_to = (addr[0], addr[1])

    def _run(self) -> None:
        try:
            sched = self.schedule
            times = (sched.t / self.speed).tolist()
            eps = sched.endpoint.tolist()
            t0 = time.perf_counter()
            i, n = 0, len(times)
            while i < n and not self._stop.is_set():
                self._poll_senders()
                now = time.perf_counter() - t0
                while i < n and times[i] <= now + _BATCH_S:
                    ep = self.endpoints[eps[i]]
                    with contextlib.suppress(OSError):  # nobody listening yet is fine
                        self._sockets[eps[i]].sendto(self._packets[i], ep.send_to)
                        ep.sent += 1
                    i += 1
                if i < n:
                    self._stop.wait(min(_MAX_SLEEP_S, max(0.0, times[i] - now)))
        except BaseException as exc:  # surfaced through .error; a daemon thread must not die loud
            self.error = exc
        finally:
            self._done.set()


# --- command line -------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", type=Path, help="the .tlog to play back")
    parser.add_argument("--speed", type=positive_float, default=1.0,
                        help="times real time (default %(default)g)")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind and send to")
    parser.add_argument(
        "--base-listen-port",
        type=port,
        default=DEFAULT_BASE_LISTEN_PORT,
        help="vehicle k sends from this port + k (default %(default)s)",
    )
    parser.add_argument(
        "--base-send-port",
        type=port,
        default=DEFAULT_BASE_SEND_PORT,
        help="vehicle k sends to this port + k (default %(default)s)",
    )
    parser.add_argument(
        "--systems",
        type=system_id_list,
        default=None,
        help="comma-separated sysids to serve, in endpoint order (default: all vehicles)",
    )
    parser.add_argument("--start", type=nonnegative_float, default=None, help="skip the first S seconds")
    parser.add_argument("--end", type=positive_float, default=None, help="stop at S seconds into the log")


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    console = Console(stderr=True)
    pb = Playback(
        args.log,
        speed=args.speed,
        base_listen_port=args.base_listen_port,
        base_send_port=args.base_send_port,
        host=args.host,
        systems=args.systems,
        start_s=args.start,
        end_s=args.end,
    )
    for ep in pb.endpoints:
        console.print(
            f"system {ep.sysid}: {ep.listen[0]}:{ep.listen[1]} -> {ep.send_to[0]}:{ep.send_to[1]}"
        )
    console.print(
        f"{len(pb.schedule):,} packets over {pb.duration_s:.1f} s at {pb.speed:g}x; Ctrl-C stops"
    )
    with pb:
        while not pb.wait(0.5):
            pass
    if pb.error is not None:
        raise pb.error
    console.print(f"sent {pb.sent:,} packets")
    return 0
