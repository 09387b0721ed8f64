"""A swarm's links: every vehicle's sockets, the faults on them, one selector, sending, receiving.

:class:`SwarmLinks` owns what sits between the vehicles' MAVLink endpoints
(:class:`~sitl_mock.protocol.Endpoint`) and the network: the UDP endpoints and TCP servers
(:mod:`sitl_mock.links`), the per-vehicle link faults (loss, latency, jitter, silence, death:
:mod:`sitl_mock.faults`), the delay line, MAVLink 2 signing of what goes out, and the packet
counters. The swarm's loop asks it to wait (:meth:`SwarmLinks.select`) and to handle what
arrived (:meth:`SwarmLinks.handle`); the endpoints and the telemetry send through it.

One link per vehicle, as separate SITL instances have: vehicle i's UDP socket listens on
``listen_port(i)`` and sends to ``send_port(i)``; its TCP server is ``tcp_port(i)``. MAVLink
system ids need only be unique per link, so they may repeat across vehicles (N > 255).

Sending is the hot path at scale (tens of thousands of frames a second): a vehicle whose link
has no fault configured, on a swarm without signing, sends straight from its socket
(:meth:`SwarmLinks.send_many` for a batch of telemetry); anything else takes the general path
(fate draw, delay line, signing, TCP clients). Both count the same.
"""

from __future__ import annotations

import contextlib
import resource
import selectors
import socket
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from sitl_mock.faults import DelayLine, FaultInjector, LinkFaults
from sitl_mock.links import FrameSigner, LinkCounters, TcpServer, UdpEndpoint, free_port_base

if TYPE_CHECKING:
    from sitl_mock.protocol import Endpoint

#: rounds of one datagram per fault-free socket in one :meth:`SwarmLinks.handle` at most (the
#: per-socket read limit of :meth:`sitl_mock.links.UdpEndpoint.recv`)
UDP_ROUNDS = 64
#: file descriptors kept free beyond the swarm's sockets (selector, pipes, logs, a few clients)
FD_MARGIN = 64


def _teardown() -> contextlib.suppress:
    """Socket teardown may race a closed selector or socket: ignore exactly those errors."""
    return contextlib.suppress(KeyError, ValueError, OSError)


def ensure_fd_limit(needed: int) -> None:
    """Raise this process's open-file limit to ``needed`` (+ a margin) if the hard limit allows;
    ValueError naming the limit if it does not (1000 vehicles need 1000+ sockets, and the
    usual soft limit is 1024)."""
    want = needed + FD_MARGIN
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY or soft >= want:
        return
    if hard != resource.RLIM_INFINITY and hard < want:
        raise ValueError(f"{needed} sockets need an open-file limit of {want}, the hard limit is "
                         f"{hard} (raise it: ulimit -Hn)")
    resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))


def check_port_ranges(count: int, listen: int | None, send: int | None) -> None:
    """ValueError if the UDP listen and send port ranges leave 1..65535 or overlap (vehicle j
    would then send its telemetry to vehicle i's listen port)."""
    for name, base in (("base_listen_port", listen), ("base_send_port", send)):
        if base is not None and not (base >= 1 and base + count - 1 <= 65535):
            raise ValueError(f"{name} {base}: ports {base}..{base + count - 1} leave 1..65535")
    if listen is not None and send is not None and listen < send + count and send < listen + count:
        raise ValueError(f"UDP ports overlap: listen {listen}..{listen + count - 1}, send "
                         f"{send}..{send + count - 1}; with {count} vehicles the bases must be "
                         f">= {count} apart")


class SwarmLinks:
    """Sockets, faults, delay line and counters of all vehicles of one swarm."""

    def __init__(
        self,
        count: int,
        faults: list[LinkFaults],
        *,
        transport: str = "udp",
        bind: str = "127.0.0.1",
        target_host: str = "127.0.0.1",
        tcp_step: int = 10,
        seed: int | None = 0,
        signing_key: bytes | None = None,
        clock: Callable[[], float] = lambda: 0.0,
    ) -> None:
        if transport not in ("udp", "tcp", "both"):
            raise ValueError(f"transport must be 'udp', 'tcp' or 'both', got {transport!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"signing_key must be 32 bytes, got {len(signing_key)}")
        n = count
        self.count = n
        self.transport = transport
        self.bind = bind
        self.target_host = target_host
        self.tcp_step = tcp_step
        self.faults = faults
        self.counters = [LinkCounters() for _ in range(n)]
        self.injector = FaultInjector(seed)
        self.delayed = DelayLine()
        # MAVLink 2 signing (``--signing-key``): frames out signed here, frames in verified by
        # the endpoints.
        self.signers = [FrameSigner(signing_key) for _ in range(n)] if signing_key else None
        self.clock = clock
        self.sel = selectors.DefaultSelector()
        self.udp: list[UdpEndpoint | None] = [None] * n
        self.tcp: list[TcpServer | None] = [None] * n
        self.listen_ports: list[int | None] = [None] * n
        self.send_ports: list[int | None] = [None] * n
        self.tcp_ports: list[int | None] = [None] * n
        self.endpoints: Sequence[Endpoint] = ()  # set by the swarm (they send through us)
        self.on_tcp_client: Callable[[int], None] = lambda i: None
        # The direct path: UDP only and unsigned (per frame, a link without faults).
        self._direct = transport == "udp" and self.signers is None

    # --- opening and closing ------------------------------------------------------------------

    def open(self, base_listen: int | None, base_send: int | None, base_tcp: int | None) -> None:
        """Bind every vehicle's sockets (None: free ports are picked)."""
        n = self.count
        per_vehicle = (self.transport in ("udp", "both")) + (self.transport in ("tcp", "both"))
        ensure_fd_limit(n * per_vehicle)
        if self.transport in ("udp", "both"):
            self._open_udp(base_listen, base_send)
        if self.transport in ("tcp", "both"):
            step = self.tcp_step
            if base_tcp is None:
                base_tcp = free_port_base(n, step=step, kind=socket.SOCK_STREAM, host=self.bind)
            elif not (base_tcp >= 1 and base_tcp + step * (n - 1) <= 65535):
                raise ValueError(f"base_tcp_port {base_tcp}: ports up to "
                                 f"{base_tcp + step * (n - 1)} leave 1..65535")
            for i in range(n):
                srv = TcpServer(self.bind, base_tcp + step * i)
                self.tcp[i] = srv
                self.tcp_ports[i] = srv.port
                self.sel.register(srv.sock, selectors.EVENT_READ, ("tcpl", i))

    def _open_udp(self, base_listen: int | None, base_send: int | None) -> None:
        n = self.count
        check_port_ranges(n, base_listen, base_send)
        if base_send is None:
            base_send = free_port_base(n, host=self.target_host)
        opened: list[UdpEndpoint] = []
        for attempt in range(20):
            base = base_listen
            if base is None:
                avoid = set(range(base_send, base_send + n))
                base = free_port_base(n, host=self.bind, avoid=avoid)
            opened = []
            try:
                for i in range(n):
                    opened.append(UdpEndpoint(self.bind, base + i, self.target_host,
                                              base_send + i))
            except OSError:
                for u in opened:
                    u.close()
                if base_listen is not None or attempt == 19:
                    raise
                continue
            break
        for i, u in enumerate(opened):
            self.udp[i] = u
            self.listen_ports[i] = u.listen_port
            self.send_ports[i] = base_send + i
            self.sel.register(u.sock, selectors.EVENT_READ, ("udp", i))

    def close_sockets(self, i: int) -> None:
        u = self.udp[i]
        if u is not None:
            with _teardown():
                self.sel.unregister(u.sock)
            u.close()
            self.udp[i] = None
        s = self.tcp[i]
        if s is not None:
            for c in list(s.clients.values()):
                with _teardown():
                    self.sel.unregister(c.sock)
            with _teardown():
                self.sel.unregister(s.sock)
            s.close()
            self.tcp[i] = None

    def reopen_sockets(self, i: int) -> None:
        lp, sp, tp = self.listen_ports[i], self.send_ports[i], self.tcp_ports[i]
        if lp is not None and sp is not None:
            u = UdpEndpoint(self.bind, lp, self.target_host, sp)
            self.udp[i] = u
            self.sel.register(u.sock, selectors.EVENT_READ, ("udp", i))
        if tp is not None:
            srv = TcpServer(self.bind, tp)
            self.tcp[i] = srv
            self.sel.register(srv.sock, selectors.EVENT_READ, ("tcpl", i))

    def close(self) -> None:
        for i in range(self.count):
            self.close_sockets(i)
        self.sel.close()

    # --- sending ------------------------------------------------------------------------------

    def fate(self, i: int, way: str) -> float | None:
        """What the link faults do to one packet going ``way`` ("tx"/"rx") on vehicle ``i``'s
        link: None = dropped (and counted), 0 = now, > 0 = delayed by that many seconds."""
        f = self.faults[i]
        c = self.counters[i]
        if f.silenced or f.killed:
            setattr(c, f"{way}_dropped_silenced", getattr(c, f"{way}_dropped_silenced") + 1)
            return None
        if f.loss > 0.0 or f.delays:
            d = self.injector.fate(f)
            if d is None:
                setattr(c, f"{way}_dropped_loss", getattr(c, f"{way}_dropped_loss") + 1)
            return d
        return 0.0

    def send(self, i: int, buf: bytes) -> None:
        """Send one frame from vehicle ``i`` through its link's faults."""
        d = self.fate(i, "tx")
        if d is None:
            return
        if d > 0.0:
            self.delayed.push(self.clock() + d, ("tx", i, buf))
            return
        self.transmit(i, buf)

    def send_many(self, idx: Sequence[int], frames: Sequence[bytes]) -> None:
        """Send ``frames[k]`` from vehicle ``idx[k]``: :meth:`send` for each, with the common
        case (UDP, unsigned, no fault on the link) inlined: one ``sendto`` and a count."""
        if not self._direct:
            for i, buf in zip(idx, frames, strict=True):
                self.send(i, buf)
            return
        faults, udp, counters = self.faults, self.udp, self.counters
        for i, buf in zip(idx, frames, strict=True):
            f = faults[i]
            if f.loss or f.silenced or f.killed or f.latency or f.jitter:
                self.send(i, buf)
                continue
            c = counters[i]
            c.tx_messages += 1
            u = udp[i]
            if u is None:
                continue
            try:
                u.sock.sendto(buf, u.dest)
            except OSError:  # nobody listening, buffer full: UDP gives no guarantee
                c.tx_errors += 1

    def transmit(self, i: int, buf: bytes) -> None:
        """Put one frame on vehicle ``i``'s sockets now (signed if the swarm signs)."""
        if self.signers is not None:
            buf = self.signers[i].sign(buf)
        c = self.counters[i]
        c.tx_messages += 1
        u = self.udp[i]
        if u is not None and not u.send(buf):
            c.tx_errors += 1
        s = self.tcp[i]
        if s is not None and s.clients:
            s.send(buf)

    # --- receiving ----------------------------------------------------------------------------

    def select(self, timeout: float) -> list[tuple[selectors.SelectorKey, int]]:
        """Wait up to ``timeout`` s for any socket; [] when the selector is closed."""
        try:
            return self.sel.select(timeout)
        except (OSError, ValueError):  # selector closed during shutdown
            return []

    def handle(self, events: list[tuple[selectors.SelectorKey, int]]) -> None:
        """Read every ready socket and hand what arrived to the vehicles' endpoints.

        A fault-free UDP link gives one datagram per round and the rounds repeat (a non-blocking
        select) until no such socket has more, so a datagram costs one ``recvfrom``, not the two
        of reading until EAGAIN; everything queued now is still delivered in this call. Links
        with faults are drained at once, in the order the selector gave, so the fault draws
        (one shared, seeded random stream) come in the same order as ever."""
        for _ in range(UDP_ROUNDS):
            more = False
            for key, _mask in events:
                kind, i = key.data[0], key.data[1]
                if kind == "udp":
                    more = self._on_udp(i) or more
                elif kind == "tcpl":
                    self._on_tcp_accept(i)
                elif kind == "tcpc":
                    self._on_tcp_data(i, key.data[2])
            if not more:
                return
            events = [e for e in self.select(0.0) if e[0].data[0] == "udp"]

    def _on_udp(self, i: int) -> bool:
        """Handle what vehicle ``i``'s UDP socket holds: one datagram on a fault-free link
        (True: there may be more), else all of them."""
        u = self.udp[i]
        if u is None:
            return False
        f = self.faults[i]
        if not (f.loss or f.silenced or f.killed or f.latency or f.jitter):
            try:
                data, addr = u.sock.recvfrom(65535)
            except OSError:  # EAGAIN, or e.g. ECONNREFUSED from an earlier send
                return False
            self.deliver(i, data, addr)  # no fault: no draw, as fate() would give 0
            return True
        for data, addr in u.recv():
            d = self.fate(i, "rx")
            if d is None:
                continue
            if d > 0.0:
                self.delayed.push(self.clock() + d, ("rx", i, data, addr))
                continue
            self.deliver(i, data, addr)
        return False

    def deliver(self, i: int, data: bytes, addr: tuple[str, int]) -> None:
        u = self.udp[i]
        if u is None:
            return
        u.learn(addr)  # PX4 replies to the last sender
        t = self.clock()
        ep = self.endpoints[i]
        ep.on_datagram(data, t)
        ep.flush_events(t)

    def _on_tcp_accept(self, i: int) -> None:
        srv = self.tcp[i]
        if srv is None:
            return
        for c in srv.accept():
            self.sel.register(c.sock, selectors.EVENT_READ, ("tcpc", i, c.sock.fileno()))
            self.on_tcp_client(i)

    def _on_tcp_data(self, i: int, fd: int) -> None:
        srv = self.tcp[i]
        if srv is None:
            return
        client = srv.clients.get(fd)
        if client is None:
            return
        data = srv.recv(fd)
        if data is None:
            with _teardown():
                self.sel.unregister(client.sock)
            return
        if not data:
            return
        f = self.faults[i]
        c = self.counters[i]
        ep = self.endpoints[i]
        c.rx_bytes += len(data)
        if f.silenced or f.killed:
            c.rx_dropped_silenced += 1
            return
        t = self.clock()
        for msg in ep.parse(client.parser, data):
            d = self.fate(i, "rx")
            if d is None:
                continue
            if d > 0.0:
                self.delayed.push(t + d, ("rxmsg", i, msg))
                continue
            ep.dispatch(msg, t)
        ep.flush_events(t)

    def pump_delayed(self, t: float) -> None:
        """Release the packets whose latency has passed at simulated time ``t``."""
        for item in self.delayed.pop_due(t):
            kind, i = item[0], item[1]
            f = self.faults[i]
            if f.killed or f.silenced:
                continue
            if kind == "tx":
                self.transmit(i, item[2])
            elif kind == "rx":
                self.deliver(i, item[2], item[3])
            else:
                self.endpoints[i].dispatch(item[2], t)
                self.endpoints[i].flush_events(t)
