"""Past 255 vehicles: system ids repeat, each vehicle on its own link, and batched telemetry.

MAVLink system ids are 8 bit and need only be unique per link; the mock gives every vehicle its
own UDP port pair, so vehicle i and i + 255 share a system id and are told apart by port. The
batched telemetry encoder must give the bytes the per-frame one gives.
"""

from __future__ import annotations

import socket

import numpy as np
import pytest

from gcs_ptpf.mavlink.wire import Frame, split_datagram
from sitl_mock import MockSwarm, wire
from sitl_mock import telemetry as tm
from sitl_mock.cli import PX4_LISTEN_BASE, build_parser, listen_base, swarm_from_args
from sitl_mock.transport import check_port_ranges, ensure_fd_limit

N = 300
HEARTBEAT_ONLY = {m: 0.0 for m in tm.DEFAULT_RATES if m != tm.HEARTBEAT}


def _frames(sock: socket.socket) -> list[Frame]:
    out = []
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return out
        out += [f for f in split_datagram(data) if isinstance(f, Frame)]


def _command(fr: wire.Framer, target: int, command: int, *p: float) -> bytes:
    params = [*p] + [0.0] * (7 - len(p))
    return fr.encode(fr.mav.command_long_encode(target, 1, command, 0, *params))


@pytest.mark.network
@pytest.mark.timeout(120)
def test_300_vehicles_repeat_system_ids_each_on_its_own_link() -> None:
    ensure_fd_limit(2 * N + 64)  # the swarm's sockets and this test's
    s = MockSwarm(N, response="ideal", physics_rate=250.0, telemetry_rate=0.0,
                  stream_rates=HEARTBEAT_ONLY)
    socks: list[socket.socket] = []
    try:
        assert s.sysids[:3] == [1, 2, 3] and s.sysids[254:257] == [255, 1, 2]
        assert len({s.listen_port(i) for i in range(N)} | {s.send_port(i) for i in range(N)}) \
            == 2 * N  # one port pair per vehicle, none shared
        for i in range(N):
            k = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            k.bind(("127.0.0.1", s.send_port(i)))
            k.setblocking(False)
            socks.append(k)
        s.advance(1.1)  # heartbeats at 1 Hz, phases spread over the second
        for i, k in enumerate(socks):
            beats = [f for f in _frames(k) if f.msgid == 0]
            assert beats and {f.sysid for f in beats} == {1 + i % 255}, i
        # Vehicle 255 is system 1, like vehicle 0: a command on its link reaches it alone.
        fr = wire.Framer(255, 190)
        socks[255].sendto(_command(fr, 1, 400, 1), ("127.0.0.1", s.listen_port(255)))
        # Negative control: system 2 is vehicle 1, but on vehicle 0's link a command for
        # system 2 is another system's: FAILED, and vehicle 1 stays disarmed.
        socks[0].sendto(_command(fr, 2, 400, 1), ("127.0.0.1", s.listen_port(0)))
        s.advance(0.05)
        acks = {i: [f for f in _frames(socks[i]) if f.msgid == 77] for i in (0, 1, 255)}
        assert [(f.sysid, f.payload[2]) for f in acks[255]] == [(1, 0)]  # ACCEPTED
        assert [(f.sysid, f.payload[2]) for f in acks[0]] == [(1, 4)]  # FAILED
        assert acks[1] == []
        armed = [s.vehicle(i).armed for i in range(N)]
        assert armed[255] and sum(armed) == 1
    finally:
        for k in socks:
            k.close()
        s.stop()


def test_sysid_base_and_the_cli_listen_ports() -> None:
    s = MockSwarm(3, sysid_base=254, response="ideal")
    try:
        assert s.sysids == [254, 255, 1]
    finally:
        s.stop()
    # auto: PX4's 14580 up to 40 vehicles, past the send range beyond (14540 + 40 = 14580)
    assert listen_base("auto", 14540, 40) == PX4_LISTEN_BASE
    assert listen_base("auto", 14540, 1000) == 15540
    assert listen_base(14700, 14540, 10) == 14700
    with pytest.raises(ValueError, match="overlap"):
        check_port_ranges(100, 14600, 14540)
    with pytest.raises(ValueError, match=r"leave 1\.\.65535"):
        check_port_ranges(1000, 65000, 14540)
    with pytest.raises(ValueError, match="sysid_base"):
        swarm_from_args(build_parser().parse_args(["--count", "2", "--sysid-base", "0"]))


def test_batched_telemetry_is_byte_identical_to_the_per_frame_encoder() -> None:
    rng = np.random.default_rng(3)
    n = 12
    s = MockSwarm(n, response="ideal", transport="tcp")  # no UDP socket is sent to here
    try:
        P = rng.normal(0, 30, (n, 3))
        P[:3] = s.spawn[:3]  # at rest on the spawn point: zero fields, truncated payloads
        Q = rng.normal(0, 3, (n, 3))
        Q[:3] = 0.0
        A = rng.normal(0, 2, (n, 3))
        yaw = rng.uniform(-3, 3, n)
        rate = rng.uniform(-1, 1, n)
        idx = np.array([0, 1, 2, 5, 7, 11])
        for msgid in s.streams.ids:
            seqs = [f.mav.seq for f in s.framers]
            ref = list(s.encoder.encode(msgid, idx, 12.345, P, Q, A, yaw, rate))
            for f, q in zip(s.framers, seqs, strict=True):
                f.mav.seq = q
            il, frames = s.encoder.encode_batch(msgid, idx, 12.345, P, Q, A, yaw, rate)
            assert list(zip(il, frames, strict=True)) == ref, msgid
            if msgid == tm.LOCAL_POSITION_NED:  # at rest: a truncated payload (time only)
                assert len(frames[0]) < 10 + wire.LOCAL_POSITION_NED.length + 2 == len(frames[3])
    finally:
        s.stop()
