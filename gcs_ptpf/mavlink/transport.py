"""Byte transports of our own: UDP in/out, TCP, serial, behind one factory.

A vehicle link reads bytes and writes bytes; what carries them is a :class:`Transport`. Both
codecs sit on it: the fast one (:mod:`gcs_ptpf.mavlink.wire`) frames whole datagrams, pymavlink
(:mod:`gcs_ptpf.mavlink.transport_pymavlink`) parses byte streams and encodes the rest. The link
never sees a socket, a serial port or a pymavlink connection.

Why not pymavlink's ``mavfile``: the loop needs who sent each datagram (to pin a vehicle's
address against spoofers), a TCP reconnect that never sleeps inside a read (pymavlink's sleeps
1 s per retry: one dead vehicle stalled the whole loop 6 s), and a descriptor whose replacement
it can see. Reaching into ``mavudp.port`` / ``clients`` / ``mavtcp.retries`` for that broke
silently with any pymavlink release; here it is ours. The shape is pymavlink's (one class per
kind behind :func:`open_transport`, like ``mavutil.mavlink_connection``).

Adding a kind: a :class:`Transport` subclass and an entry in :data:`TRANSPORTS`
(docs/how-to-add.md, "Add a transport").
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import select
import socket
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, ClassVar

Address = tuple[str, int]
#: the largest datagram read (UDP's own limit)
UDP_MAX = 65535
#: bytes read from a stream per call
STREAM_CHUNK = 65535
#: s between reconnection attempts of a TCP link whose peer closed it (or a dead serial port)
RECONNECT_INTERVAL = 1.0
#: first connection of a TCP link: attempts, s apart (pymavlink's defaults: a vehicle started a
#: few seconds after the ground station is still reached)
CONNECT_ATTEMPTS = 6
CONNECT_DELAY = 1.0
#: s a connection attempt may take (the first blocks that long at most; a reconnection is
#: given up after it and tried again RECONNECT_INTERVAL after its start)
CONNECT_TIMEOUT = 3.0
_IN_PROGRESS = (errno.EINPROGRESS, errno.EWOULDBLOCK, errno.EALREADY)


class Transport(ABC):
    """A non-blocking byte carrier for one link.

    ``read`` returns ``(data, sender)`` or ``None`` when nothing is available now; ``sender`` is
    the datagram's source address on a listening UDP transport (``udpin``) and ``None`` otherwise.
    ``write`` sends one buffer (raises :class:`OSError` when the carrier failed; a dead peer of a
    stream transport is reconnected at most every :data:`RECONNECT_INTERVAL`, never blocking a
    read for longer than one connect attempt).
    """

    #: each read is whole frames (UDP): the fast codec may frame it, a cut frame is garbage
    datagram: ClassVar[bool] = False

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        #: bumped whenever the descriptor is replaced (reconnect, accept): a selector re-registers
        self.generation = 0

    @abstractmethod
    def fileno(self) -> int:
        """The descriptor to wait on (select/poll), -1 if there is none now."""

    @abstractmethod
    def read(self) -> tuple[bytes, Address | None] | None:
        """What is available now (see class doc), without blocking."""

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Send ``data``; :class:`OSError` when it could not be."""

    @abstractmethod
    def close(self) -> None:
        """Release the descriptor (twice is fine)."""

    def pin(self, addr: Address) -> None:  # noqa: B027  (only listening UDP transports pin)
        """Send only to ``addr`` from now on (listening UDP transports; others ignore it)."""

    @property
    def pinned(self) -> Address | None:
        """The one address written to (listening UDP), else None."""
        return None


def _split_hostport(spec: str, kind: str) -> Address:
    host, sep, port = spec.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"{kind}: expected HOST:PORT, got {spec!r}")
    return host, int(port)


class UdpInTransport(Transport):
    """``udpin:HOST:PORT``: listen; answer the address the vehicle speaks from (:meth:`pin`).

    Nothing is sent before an address is pinned: a listening link does not know where its
    vehicle is until the vehicle speaks (pymavlink would send to every sender, foreign ones
    included)."""

    datagram = True

    def __init__(self, spec: str, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(clock)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.sock.bind(_split_hostport(spec, "udpin"))
            self.sock.setblocking(False)
        except BaseException:
            self.sock.close()
            raise
        self._pinned: Address | None = None

    @property
    def local_address(self) -> Address:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> tuple[bytes, Address | None] | None:
        try:
            data, addr = self.sock.recvfrom(UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return None
        return (data, addr) if data else None

    def write(self, data: bytes) -> None:
        if self._pinned is not None:
            self.sock.sendto(data, self._pinned)

    def pin(self, addr: Address) -> None:
        self._pinned = addr

    @property
    def pinned(self) -> Address | None:
        return self._pinned

    def close(self) -> None:
        self.sock.close()


class UdpOutTransport(Transport):
    """``udpout:HOST:PORT`` (send to the vehicle's port, read its answers on our own socket);
    ``udpbcast:`` broadcasts until the first answer, then sends to whoever answered."""

    datagram = True

    def __init__(self, spec: str, clock: Callable[[], float] = time.monotonic,
                 broadcast: bool = False) -> None:
        super().__init__(clock)
        host, port = _split_hostport(spec, "udpout")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if broadcast:
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
            self.sock.setblocking(False)
            # resolved once: a hostname lookup per setpoint would cost more than the send
            self.destination: Address = (socket.gethostbyname(host), port)
        except BaseException:
            self.sock.close()
            raise
        self._broadcast = broadcast

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> tuple[bytes, Address | None] | None:
        try:
            data, addr = self.sock.recvfrom(UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return None
        except ConnectionRefusedError:  # ICMP port unreachable for an earlier send: no data
            return None
        if self._broadcast and data:
            self._broadcast, self.destination = False, (str(addr[0]), int(addr[1]))
        return (data, None) if data else None

    def write(self, data: bytes) -> None:
        self.sock.sendto(data, self.destination)

    def close(self) -> None:
        self.sock.close()


class TcpTransport(Transport):
    """``tcp:HOST:PORT``: a client connection; a peer that went away is reconnected, one
    immediate attempt, then at most every :data:`RECONNECT_INTERVAL` (never a sleep).

    Reconnections are non-blocking connects, completed by later reads: a blocking one to a
    host that does not answer would hold the whole loop for the system's SYN timeout (minutes);
    pymavlink's did. Only the first connection, at start-up, blocks (up to CONNECT_TIMEOUT)."""

    def __init__(self, spec: str, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(clock)
        self.destination = _split_hostport(spec, "tcp")
        self.sock: socket.socket | None = None
        self._pending: socket.socket | None = None  # a reconnection under way
        self._attempt_at = -math.inf
        for k in range(CONNECT_ATTEMPTS):
            try:
                self._connect(blocking=True)
                break
            except OSError:
                if k == CONNECT_ATTEMPTS - 1:
                    raise
                time.sleep(CONNECT_DELAY)

    def _connect(self, blocking: bool = False) -> None:
        """Connect (blocking: at start-up), or start connecting (see :meth:`_completed`)."""
        self._attempt_at = self.clock()
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if blocking:
                s.settimeout(CONNECT_TIMEOUT)
                s.connect(self.destination)
            else:
                s.setblocking(False)
                err = s.connect_ex(self.destination)
                if err in _IN_PROGRESS:
                    self._pending = s
                    return
                if err:
                    raise OSError(err, f"tcp {self.destination[0]}:{self.destination[1]}: {os.strerror(err)}")
            s.setblocking(False)
        except BaseException:
            s.close()
            raise
        self.sock = s
        self.generation += 1

    def _completed(self) -> None:
        """A pending reconnection: connected (it becomes the socket), still under way (nothing),
        or failed / timed out (OSError; the next attempt after RECONNECT_INTERVAL)."""
        p = self._pending
        assert p is not None
        _r, writable, _x = select.select([], [p], [], 0)
        if not writable:
            if self.clock() - self._attempt_at < CONNECT_TIMEOUT:
                return
            err = errno.ETIMEDOUT
        else:
            err = p.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
        self._pending = None
        if err:
            p.close()
            raise OSError(err, f"tcp {self.destination[0]}:{self.destination[1]}: {os.strerror(err)}")
        self.sock = p
        self.generation += 1

    def _drop(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None
            self.generation += 1

    def _ensure(self) -> socket.socket | None:
        """The connected socket, reconnecting if the interval allows (OSError if that fails)."""
        if self.sock is None:
            if self._pending is not None:
                self._completed()
            elif self.clock() - self._attempt_at >= RECONNECT_INTERVAL:
                self._connect()
        return self.sock

    def fileno(self) -> int:
        return self.sock.fileno() if self.sock is not None else -1

    def read(self) -> tuple[bytes, Address | None] | None:
        sock = self._ensure()
        if sock is None:
            return None
        try:
            data = sock.recv(STREAM_CHUNK)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:  # reset: the peer died; try it again at once, as on EOF
            self._drop()
            self._connect()
            return None
        if not data:  # EOF: the peer closed
            self._drop()
            self._connect()
            return None
        return data, None

    def write(self, data: bytes) -> None:
        sock = self._ensure()
        if sock is None:
            raise ConnectionError(f"tcp {self.destination[0]}:{self.destination[1]}: not connected")
        try:
            sock.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            self._drop()
            raise

    def close(self) -> None:
        self._drop()
        if self._pending is not None:
            self._pending.close()
            self._pending = None


class TcpInTransport(Transport):
    """``tcpin:HOST:PORT``: listen and serve the one vehicle that connects (a newer connection
    replaces it; a closed one makes room for the next)."""

    def __init__(self, spec: str, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(clock)
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind(_split_hostport(spec, "tcpin"))
            self.listener.listen(1)
            self.listener.setblocking(False)
        except BaseException:
            self.listener.close()
            raise
        self.sock: socket.socket | None = None

    @property
    def local_address(self) -> Address:
        host, port = self.listener.getsockname()[:2]
        return str(host), int(port)

    def fileno(self) -> int:
        return (self.sock or self.listener).fileno()

    def _drop(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None
            self.generation += 1

    def read(self) -> tuple[bytes, Address | None] | None:
        if self.sock is None:
            try:
                conn, _addr = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return None
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self.sock = conn
            self.generation += 1
        try:
            data = self.sock.recv(STREAM_CHUNK)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError:
            self._drop()
            return None
        if not data:
            self._drop()
            return None
        return data, None

    def write(self, data: bytes) -> None:
        if self.sock is None:
            return  # nobody connected yet: nothing to say it to
        try:
            self.sock.sendall(data)
        except (BrokenPipeError, ConnectionResetError):
            self._drop()
            raise

    def close(self) -> None:
        self._drop()
        self.listener.close()


class SerialTransport(Transport):
    """``/dev/ttyX[,BAUD]`` or ``COMn[,BAUD]`` through pyserial, non-blocking (timeout 0); a port
    that fails is reopened at most every :data:`RECONNECT_INTERVAL` (a USB radio re-plugged)."""

    def __init__(self, spec: str, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(clock)
        device, _sep, baud = spec.partition(",")
        if "," in spec and os.path.exists(spec):  # a device whose name has a comma
            device, baud = spec, ""
        self.device = device
        self.baud = int(baud) if baud else 115200
        self.port: Any = None
        self._attempt_at = -math.inf
        self._open()

    def _open(self) -> None:
        import serial  # pyserial: imported only when a serial link is opened

        self._attempt_at = self.clock()
        # opened at 1200 baud, then set: works around a Linux kernel bug where the first rate
        # set is ignored (what pymavlink does)
        port = serial.Serial(self.device, 1200, timeout=0, write_timeout=0,
                             dsrdtr=False, rtscts=False, xonxoff=False)
        port.baudrate = self.baud
        self.port = port
        self.generation += 1

    def _drop(self) -> None:
        if self.port is not None:
            with contextlib.suppress(Exception):
                self.port.close()
            self.port = None
            self.generation += 1

    def _ensure(self) -> Any:
        if self.port is None:
            if self.clock() - self._attempt_at < RECONNECT_INTERVAL:
                return None
            try:
                self._open()
            except Exception as exc:  # pyserial raises SerialException (an OSError subclass)
                raise OSError(f"serial {self.device}: {exc}") from exc
        return self.port

    def fileno(self) -> int:
        try:
            return int(self.port.fileno()) if self.port is not None else -1
        except Exception:  # pyserial on Windows has no descriptor
            return -1

    def read(self) -> tuple[bytes, Address | None] | None:
        port = self._ensure()
        if port is None:
            return None
        try:
            data = port.read(STREAM_CHUNK)
        except Exception:  # unplugged: reopened later
            self._drop()
            return None
        return (bytes(data), None) if data else None

    def write(self, data: bytes) -> None:
        port = self._ensure()
        if port is None:
            raise OSError(f"serial {self.device}: not open")
        try:
            port.write(data)
        except Exception as exc:
            self._drop()
            raise OSError(f"serial {self.device}: {exc}") from exc

    def close(self) -> None:
        self._drop()


#: connection-string scheme -> transport factory (the serial form has no scheme, see below)
TRANSPORTS: dict[str, Callable[[str, Callable[[], float]], Transport]] = {
    "udpin": UdpInTransport,
    "udp": UdpInTransport,  # pymavlink's meaning of "udp:": listen
    "udpout": UdpOutTransport,
    "udpbcast": lambda spec, clock: UdpOutTransport(spec, clock, broadcast=True),
    "tcp": TcpTransport,
    "tcpin": TcpInTransport,
}


def open_transport(endpoint: str, clock: Callable[[], float] = time.monotonic) -> Transport:
    """The transport for a connection string (``udpin:HOST:PORT``, ``udpout:``, ``udpbcast:``,
    ``tcp:``, ``tcpin:``, else a serial device ``/dev/ttyX[,BAUD]`` / ``COMn[,BAUD]``); raises
    :class:`OSError` (or :class:`ValueError` for a malformed string) when it cannot be opened."""
    scheme, sep, rest = endpoint.partition(":")
    factory = TRANSPORTS.get(scheme) if sep else None
    if factory is not None:
        return factory(rest, clock)
    return SerialTransport(endpoint, clock)
