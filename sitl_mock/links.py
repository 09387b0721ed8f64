"""Transports: one vehicle's UDP endpoint (PX4 SITL convention) and TCP server (ArduPilot SITL).

UDP, as PX4 SITL's offboard link: the vehicle's socket is bound to its listen port
(14580 + i) and sends to the send port (14540 + i) on the target host until a packet arrives;
from then on it replies to whoever spoke last, as PX4's MAVLink module does. So a client
with ``udpin:0.0.0.0:14540`` learns the vehicle's address from the first telemetry packet.

TCP, as ArduPilot SITL (``tcp:127.0.0.1:5760 + 10 i``): the vehicle listens; every accepted
client gets all telemetry and has its own parser. A client that does not read is not allowed
to block the swarm: frames beyond ``TCP_BACKLOG`` bytes queued for it are dropped, whole.
"""

from __future__ import annotations

import contextlib
import errno
import socket
from dataclasses import dataclass, field
from typing import Any

from sitl_mock.wire import new_parser

UDP_RCVBUF = 1 << 20
TCP_BACKLOG = 256 * 1024
_AGAIN = (errno.EAGAIN, errno.EWOULDBLOCK)


@dataclass
class LinkCounters:
    """Packet-level counts for one vehicle (the vehicle counts setpoint outcomes itself)."""

    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_messages: int = 0
    rx_bad: int = 0  # corrupted, truncated or garbage frames/bytes runs
    rx_unknown: int = 0  # well-formed frames of message ids the dialect does not know
    rx_unhandled: int = 0  # known messages the mock does not act on
    rx_unsigned: int = 0  # with a signing key: unsigned frames refused
    rx_bad_signature: int = 0  # with a signing key: wrong signatures and replays refused
    rx_dropped_loss: int = 0
    rx_dropped_silenced: int = 0
    tx_messages: int = 0
    tx_dropped_loss: int = 0
    tx_dropped_silenced: int = 0
    tx_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class FrameSigner:
    """A vehicle's outgoing signature (``--signing-key``): every frame it sends signed, with a
    strictly increasing timestamp, as PX4 and ArduPilot do once a key is set."""

    def __init__(self, key: bytes, link_id: int = 0) -> None:
        from gcs_ptpf.mavlink.signing import timestamp_now

        self.key = key
        self.link_id = link_id
        self.timestamp = timestamp_now()

    def sign(self, buf: bytes) -> bytes:
        from gcs_ptpf.mavlink.signing import sign_frames, timestamp_now

        signed, self.timestamp = sign_frames(buf, self.key, self.link_id,
                                             max(self.timestamp, timestamp_now() - 1))
        return signed


class UdpEndpoint:
    """A vehicle's UDP socket: bound to the listen port, sending to the (learned) peer."""

    def __init__(self, bind: str, listen_port: int, target_host: str, send_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):  # platform limits: keep the default buffer
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF)
        self.sock.bind((bind, listen_port))
        self.sock.setblocking(False)
        self.listen_port = self.sock.getsockname()[1]
        self.dest: tuple[str, int] = (target_host, send_port)
        self.default_dest = self.dest

    def fileno(self) -> int:
        return self.sock.fileno()

    def send(self, buf: bytes) -> bool:
        try:
            self.sock.sendto(buf, self.dest)
            return True
        except OSError:
            # Nobody listening (ICMP unreachable reported on a later call), buffer full: UDP
            # gives no guarantee, and the mock must not die of it.
            return False

    def recv(self, limit: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        for _ in range(limit):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break  # e.g. ECONNREFUSED from an earlier send
            out.append((data, addr))
        return out

    def learn(self, addr: tuple[str, int]) -> None:
        self.dest = addr

    def close(self) -> None:
        self.sock.close()


@dataclass
class TcpClient:
    sock: socket.socket
    parser: Any = field(default_factory=new_parser)
    out: bytearray = field(default_factory=bytearray)
    dropped: int = 0


class TcpServer:
    """A vehicle's TCP server: accepts clients, broadcasts frames to them, never blocks."""

    def __init__(self, bind: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((bind, port))
        self.sock.listen(4)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.clients: dict[int, TcpClient] = {}

    def fileno(self) -> int:
        return self.sock.fileno()

    def accept(self) -> list[TcpClient]:
        new = []
        while True:
            try:
                conn, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            c = TcpClient(conn)
            self.clients[conn.fileno()] = c
            new.append(c)
        return new

    def send(self, buf: bytes) -> bool:
        ok = False
        for fd, c in list(self.clients.items()):
            if c.out:
                self._flush(fd, c)
            if len(c.out) + len(buf) > TCP_BACKLOG:
                c.dropped += 1
                continue
            if c.out:
                c.out += buf
                ok = True
                continue
            try:
                n = c.sock.send(buf)
            except OSError as e:
                if e.errno in _AGAIN:
                    c.out += buf
                    ok = True
                else:
                    self.drop(fd)
                continue
            if n < len(buf):
                c.out += buf[n:]
            ok = True
        return ok

    def _flush(self, fd: int, c: TcpClient) -> None:
        try:
            n = c.sock.send(c.out)
        except OSError as e:
            if e.errno not in _AGAIN:
                self.drop(fd)
            return
        del c.out[:n]

    def recv(self, fd: int) -> bytes | None:
        """Bytes from client ``fd``; None when it closed (it is then dropped)."""
        c = self.clients.get(fd)
        if c is None:
            return None
        try:
            data = c.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self.drop(fd)
            return None
        if not data:
            self.drop(fd)
            return None
        return data

    def drop(self, fd: int) -> None:
        c = self.clients.pop(fd, None)
        if c is not None:
            with contextlib.suppress(OSError):
                c.sock.close()

    def close(self) -> None:
        for fd in list(self.clients):
            self.drop(fd)
        self.sock.close()


def free_port_base(
    count: int, step: int = 1, kind: int = socket.SOCK_DGRAM, host: str = "127.0.0.1",
    avoid: set[int] | None = None, tries: int = 200, low: int = 20000, high: int = 60000,
) -> int:
    """A base port such that ``base + step*i`` (i < count) can all be bound now.

    Random bases keep concurrent test runs apart; the ports are released again, so a caller
    that needs them held must bind them itself (MockSwarm binds its own listen ports).
    """
    import random

    rng = random.Random()
    avoid = avoid or set()
    span = step * (count - 1) + 1
    for _ in range(tries):
        base = rng.randrange(low, high - span)
        ports = [base + step * i for i in range(count)]
        if avoid.intersection(ports):
            continue
        socks = []
        try:
            for p in ports:
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                if kind == socket.SOCK_STREAM:
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((host, p))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError(f"no free range of {count} ports found")
