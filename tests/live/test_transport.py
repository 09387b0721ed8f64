"""Our transports over real loopback sockets and a pty, both codecs on them, and the pymavlink
range the code is held to (pyproject's declared range, the attributes we rely on)."""

from __future__ import annotations

import os
import re
import socket
import time
import tomllib
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.mavlink import transport as tr
from gcs_ptpf.mavlink.link import MASK_ACCEL_ONLY, VehicleLink
from gcs_ptpf.mavlink.transport_pymavlink import PYMAVLINK_API, PYMAVLINK_SIGNING_API, PymavlinkCodec

pytestmark = pytest.mark.network

ROOT = Path(__file__).resolve().parents[2]
SYSID = 4


def _wait(cond: Callable[[], object], what: str, timeout: float = 3.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, what
        time.sleep(0.002)


def _read(t: tr.Transport, timeout: float = 3.0) -> tuple[bytes, tr.Address | None]:
    got: list[tuple[bytes, tr.Address | None]] = []

    def once() -> bool:
        r = t.read()
        if r is not None:
            got.append(r)
        return bool(got)

    _wait(once, "nothing read")
    return got[0]


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s


def _vehicle_frames() -> tuple[bytes, bytes]:
    v = mavlink2.MAVLink(None, srcSystem=SYSID, srcComponent=1)
    hb = bytes(v.heartbeat_encode(2, 12, 0x81, 0, 4).pack(v))
    pos = bytes(v.local_position_ned_encode(500, 1.0, 2.0, -3.0, 0.5, 0.25, 0.125).pack(v))
    return hb, pos


def _expected_setpoint(seq: int) -> bytes:
    ref = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    ref.seq = seq
    return bytes(ref.set_position_target_local_ned_encode(
        7, SYSID, 1, 1, MASK_ACCEL_ONLY, 0, 0, 0, 0, 0, 0, 0.5, -0.25, 1.0, 0, 0).pack(ref))


# --- UDP ----------------------------------------------------------------------------------------


def test_udpin_answers_only_the_pinned_address() -> None:
    t = tr.open_transport("udpin:127.0.0.1:0")
    vehicle, stranger = _udp(), _udp()
    try:
        assert isinstance(t, tr.UdpInTransport) and t.datagram
        here = t.local_address
        vehicle.sendto(b"hello", here)
        data, sender = _read(t)
        assert data == b"hello" and sender == vehicle.getsockname()
        stranger.sendto(b"me too", here)
        assert _read(t)[1] == stranger.getsockname()
        t.write(b"before pin")  # negative control: nobody pinned, nothing sent to anyone
        t.pin(vehicle.getsockname())
        t.write(b"setpoint")
        assert vehicle.recv(64) == b"setpoint"  # the first thing it ever received
        stranger.settimeout(0.2)
        with pytest.raises(TimeoutError):
            stranger.recv(64)
    finally:
        t.close()
        vehicle.close()
        stranger.close()


def test_udpout_sends_to_its_destination_and_reads_the_answers() -> None:
    vehicle = _udp()
    host, port = vehicle.getsockname()
    t = tr.open_transport(f"udpout:{host}:{port}")
    try:
        assert isinstance(t, tr.UdpOutTransport) and t.datagram
        t.write(b"ping")
        data, back = vehicle.recvfrom(64)
        assert data == b"ping"
        vehicle.sendto(b"pong", back)
        assert _read(t) == (b"pong", None)  # no sender: only a listening link pins
    finally:
        t.close()
        vehicle.close()


# --- TCP ----------------------------------------------------------------------------------------


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_tcp_reconnects_once_at_once_then_at_most_every_interval_without_blocking() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(2)
    server.settimeout(2.0)
    host, port = server.getsockname()
    clock = _Clock()
    t = tr.open_transport(f"tcp:{host}:{port}", clock)
    try:
        assert isinstance(t, tr.TcpTransport) and not t.datagram
        peer, _ = server.accept()
        gen = t.generation
        peer.sendall(b"abc")
        assert _read(t) == (b"abc", None)
        t.write(b"xyz")
        assert peer.recv(16) == b"xyz"
        peer.close()  # the vehicle restarts: EOF, reconnected at once (the server still listens)
        _wait(lambda: t.read() is None and t.generation >= gen + 2, "no reconnect")
        peer, _ = server.accept()
        peer.sendall(b"again")
        assert _read(t) == (b"again", None)
        # now the vehicle is gone for good: one immediate attempt refused ...
        peer.close()
        server.close()
        with pytest.raises(OSError):
            _wait(lambda: t.read() is not None, "never refused")
        assert t.fileno() == -1
        # ... then nothing tried (so nothing to block on) until RECONNECT_INTERVAL has passed
        attempted = t._attempt_at
        assert all(t.read() is None for _ in range(100))
        with pytest.raises(OSError):
            t.write(b"lost")
        assert t._attempt_at == attempted and t._pending is None
        clock.t += tr.RECONNECT_INTERVAL
        with pytest.raises(OSError):  # tried again (a non-blocking connect), refused again
            _wait(lambda: t.read() is not None, "not tried again")
    finally:
        t.close()
        server.close()


def test_tcpin_serves_the_vehicle_that_connects() -> None:
    t = tr.open_transport("tcpin:127.0.0.1:0")
    assert isinstance(t, tr.TcpInTransport)
    client = socket.create_connection(t.local_address, timeout=2.0)
    try:
        t.write(b"nobody yet?")  # before the accept: dropped, never raises
        client.sendall(b"hi")
        assert _read(t) == (b"hi", None) and t.generation == 1
        t.write(b"hello")
        assert client.recv(16) == b"hello"
    finally:
        client.close()
        t.close()


# --- the link on each transport: pymavlink parses the stream, setpoints byte-identical ------------


def _fly_link(endpoint: str, send: Callable[[bytes], None], recv: Callable[[], bytes]) -> None:
    link = VehicleLink(0, endpoint, SYSID)
    try:
        hb, pos = _vehicle_frames()
        send(hb + pos[:7])  # a frame split across two reads: a stream, reassembled
        send(pos[7:])
        _wait(lambda: link.poll() >= 0 and link.local is not None, f"{endpoint}: no state")
        assert link.heartbeat is not None and link.heartbeat.autopilot == 12
        assert link.local is not None and link.local.position == (1.0, 2.0, -3.0)
        assert link.counters.received == 2 and link.counters.bad == 0
        seq = link.codec.seq
        link.send_accel_setpoint(7, (0.5, -0.25, 1.0))
        want = _expected_setpoint(seq)
        got = b""
        deadline = time.monotonic() + 2.0
        while len(got) < len(want) and time.monotonic() < deadline:
            got += recv()
        assert got == want and link.codec.seq == (seq + 1) % 256
    finally:
        link.close()


def test_vehicle_link_over_tcp() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(2.0)
    host, port = server.getsockname()
    holder: list[socket.socket] = []

    def send(b: bytes) -> None:
        if not holder:
            holder.append(server.accept()[0])
            holder[0].settimeout(2.0)
        holder[0].sendall(b)
        time.sleep(0.01)  # two separate segments, two reads

    try:
        _fly_link(f"tcp:{host}:{port}", send, lambda: holder[0].recv(512))
    finally:
        for s in holder:
            s.close()
        server.close()


def test_vehicle_link_over_a_serial_pty() -> None:
    pytest.importorskip("serial")
    master, slave = os.openpty()
    try:
        name = os.ttyname(slave)
        import tty

        tty.setraw(master)

        def send(b: bytes) -> None:
            os.write(master, b)
            time.sleep(0.01)

        def recv() -> bytes:
            import select

            r, _, _ = select.select([master], [], [], 2.0)
            return os.read(master, 512) if r else b""

        _fly_link(f"{name},57600", send, recv)
    finally:
        os.close(master)
        os.close(slave)


def test_a_bad_endpoint_is_one_connection_error_naming_the_vehicle() -> None:
    with pytest.raises(ConnectionError, match=r"vehicle 3: cannot open '/dev/nonexistent-radio,57600'"):
        VehicleLink(2, "/dev/nonexistent-radio,57600", 1)


# --- pymavlink: the declared range, and only one module touches its objects -----------------------


def test_installed_pymavlink_is_inside_the_declared_range_and_has_what_we_use() -> None:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    (spec,) = [Requirement(d) for d in deps if Requirement(d).name == "pymavlink"]
    ops = {s.operator for s in spec.specifier}
    assert ops & {">=", ">"} and ops & {"<", "<="}, f"pymavlink needs a lower and an upper bound: {spec}"
    installed = metadata.version("pymavlink")
    assert spec.specifier.contains(installed), f"pymavlink {installed} outside {spec.specifier}"
    codec = PymavlinkCodec(tr.UdpOutTransport("127.0.0.1:9"), 255, 190)
    mav = codec._mav
    missing = [a for a in PYMAVLINK_API if not hasattr(mav, a)]
    missing += [f"signing.{a}" for a in PYMAVLINK_SIGNING_API if not hasattr(mav.signing, a)]
    assert not missing, f"pymavlink {installed} lacks {missing}"
    # the message classes and fields the link builds (positional: their order matters)
    fields = {
        "heartbeat": ["type", "autopilot", "base_mode", "custom_mode", "system_status", "mavlink_version"],
        "command_long": ["target_system", "target_component", "command", "confirmation"]
        + [f"param{k}" for k in range(1, 8)],
        "set_mode": ["target_system", "base_mode", "custom_mode"],
        "param_set": ["target_system", "target_component", "param_id", "param_value", "param_type"],
        "param_request_read": ["target_system", "target_component", "param_id", "param_index"],
        "set_position_target_local_ned": [
            "time_boot_ms", "target_system", "target_component", "coordinate_frame", "type_mask",
            "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate"],
    }
    for name, want in fields.items():
        cls = getattr(mavlink2, f"MAVLink_{name}_message")
        assert list(cls.fieldnames) == want, name  # the constructor's argument order


#: a pymavlink connection opened, or its internals used (the fast path once did all of these)
REACHING_IN = r"(?<![.\w])mavutil\.mavlink_connection\(|\.conn\.(port|mav|clients)|\bclients_last_alive\b"


def test_no_pymavlink_connection_is_touched_outside_its_module() -> None:
    """The transport interface holds only if nothing else reaches past it: no mavutil
    connection in the ground station, and the codec's pymavlink object used in one module."""
    offenders = []
    for path in (ROOT / "gcs_ptpf").rglob("*.py"):
        text = path.read_text()
        rel = path.relative_to(ROOT).as_posix()
        if re.search(REACHING_IN, text):
            offenders.append(rel)
        if rel != "gcs_ptpf/mavlink/transport_pymavlink.py" and re.search(r"\._mav\b", text):
            offenders.append(rel)
    assert not offenders, offenders
