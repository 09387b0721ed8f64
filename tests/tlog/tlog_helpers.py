"""Helpers for the tlog tests: logs built packet by packet with pymavlink, free ports."""

from __future__ import annotations

import socket
import struct
from pathlib import Path

DATA = Path(__file__).parents[1] / "data"
REAL_LOG = DATA / "real_arducopter_flight.tlog"
T0_US = 1_700_000_000_000_000


def mavlink(version: int = 2, sysid: int = 1, compid: int = 1, signed: bool = False):
    """A pymavlink encoder of the ardupilotmega dialect for one sender."""
    if version == 1:
        from pymavlink.dialects.v10 import ardupilotmega as dialect
    else:
        from pymavlink.dialects.v20 import ardupilotmega as dialect
    mav = dialect.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if signed:
        mav.signing.secret_key = bytes(range(32))
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
    return mav


def record(packet: bytes, time_us: int) -> bytes:
    return struct.pack(">Q", time_us) + packet


class LogBuilder:
    """Accumulate tlog records; ``offsets`` remembers where each record starts."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.packets: list[bytes] = []
        self.stamps: list[int] = []
        self.offsets: list[int] = []
        self._size = 0

    def add(self, packet: bytes, time_us: int) -> None:
        self.offsets.append(self._size)
        self.packets.append(packet)
        self.stamps.append(time_us)
        r = record(packet, time_us)
        self.chunks.append(r)
        self._size += len(r)

    def data(self) -> bytes:
        return b"".join(self.chunks)


def simple_flight(
    n: int = 200, sysid: int = 1, version: int = 2, rate_hz: float = 10.0, boot0_ms: int = 5000
) -> LogBuilder:
    """A vehicle sending LOCAL_POSITION_NED at ``rate_hz`` and a heartbeat every 10th sample,
    with GCS setpoints to it in between; stamps exact (no bursts)."""
    veh = mavlink(version, sysid, 1)
    gcs = mavlink(version, 255, 190)
    b = LogBuilder()
    for k in range(n):
        t_us = T0_US + round(k * 1e6 / rate_hz)
        boot = boot0_ms + round(k * 1000 / rate_hz)
        if k % 10 == 0:
            b.add(veh.heartbeat_encode(2, 12, 0x81 | 0x1C, 6 << 16, 4).pack(veh), t_us)
        b.add(
            veh.local_position_ned_encode(
                boot, 0.1 * k, -0.2 * k, -5.0 - 0.01 * k, 1.0, -2.0, -0.1
            ).pack(veh),
            t_us + 100,
        )
        b.add(
            gcs.set_position_target_local_ned_encode(
                k, sysid, 1, 1, 0x0C00, 0.1 * k + 0.1, -0.2 * k, -5.0, 1.0, -2.0, 0.0, 0, 0, 0, 0, 0
            ).pack(gcs),
            t_us + 200,
        )
    return b


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]
