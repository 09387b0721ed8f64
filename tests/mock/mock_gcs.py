"""A minimal pymavlink ground station for the mock's tests, driven in simulated time.

A :class:`Gcs` connects exactly as a user connects to PX4 SITL: ``udpin`` on the vehicle's send
port, replies going to wherever the vehicle's packets came from (its listen port). Tests use a
swarm that is *not* started and call :meth:`Gcs.pump`, which advances the swarm's simulated
clock in small chunks (``MockSwarm.advance``) and drains the socket after each: nothing depends
on the wall clock, so the tests judge behaviour in simulated time on a loaded machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from pymavlink import mavutil

from sitl_mock import MockSwarm

ACCEL_ONLY = 3135  # 0x0C3F: what MAVSDK sends
ACCEL_YAW_RATE = 1087  # 0x043F: acceleration, yaw rate 0
VEL_ONLY = 0x0DC7  # ignore pos, accel, yaw
POS_ONLY = 0x0DF8  # ignore vel, accel, yaw
POS_VEL = 0x0DC0  # ignore accel, yaw

PX4_HOLD = (4 << 16) | (3 << 24)
PX4_OFFBOARD = 6 << 16


class Gcs:
    """pymavlink client of one mock vehicle, pumping a synchronous swarm."""

    def __init__(self, swarm: MockSwarm, i: int, sysid: int = 255, compid: int = 190,
                 tcp: bool = False) -> None:
        self.swarm = swarm
        self.i = i
        self.target = swarm.sysids[i]
        url = (f"tcp:127.0.0.1:{swarm.tcp_port(i)}" if tcp
               else f"udpin:127.0.0.1:{swarm.send_port(i)}")
        self.conn = mavutil.mavlink_connection(url, source_system=sysid,
                                               source_component=compid, autoreconnect=False)
        self.log: list[tuple[float, Any]] = []  # (sim time of receipt, message)

    def close(self) -> None:
        self.conn.close()

    # --- receiving ----------------------------------------------------------------------------

    def drain(self) -> list[Any]:
        out = []
        while True:
            m = self.conn.recv_msg()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            m.sim_t = self.swarm.sim_time
            m.log_index = len(self.log)
            self.log.append((m.sim_t, m))
            out.append(m)
        return out

    def pump(self, seconds: float, chunk: float = 0.01,
             each: Callable[[], None] | None = None) -> None:
        """Advance simulated time by ``seconds``, draining the socket every ``chunk``."""
        end = self.swarm.sim_time + seconds
        while self.swarm.sim_time < end - 1e-9:
            if each is not None:
                each()
            self.swarm.advance(min(chunk, end - self.swarm.sim_time))
            self.drain()

    def wait(self, mtype: str, cond: Callable[[Any], bool] | None = None,
             timeout: float = 5.0, each: Callable[[], None] | None = None,
             after: Any = None) -> Any:
        """Pump until a ``mtype`` message (satisfying ``cond``) arrives; its time in .sim_t.

        Only messages received after the call are considered, or after message ``after``
        (or from log index ``after``, e.g. a command's ``ack.sent_index``).
        """
        if after is None:
            start = len(self.log)
        elif isinstance(after, int):
            start = after
        else:
            start = after.log_index + 1
        end = self.swarm.sim_time + timeout
        while True:
            for _, m in self.log[start:]:
                if m.get_type() == mtype and (cond is None or cond(m)):
                    return m
            start = len(self.log)
            if self.swarm.sim_time >= end:
                raise AssertionError(f"no {mtype} within {timeout} s of simulated time")
            self.pump(0.01, each=each)

    def request(self, msgid: int, mtype: str) -> Any:
        """MAV_CMD_REQUEST_MESSAGE: the requested message (which may precede the ACK)."""
        ack = self.command(512, msgid)
        assert ack.result == 0, ack
        return self.wait(mtype, timeout=0.1, after=ack.sent_index)

    def received(self, mtype: str) -> list[Any]:
        return [m for _, m in self.log if m.get_type() == mtype]

    def connect(self) -> Any:
        """Wait for the first heartbeat (pymavlink udpin learns the vehicle's address)."""
        hb = self.wait("HEARTBEAT", timeout=3.0)
        return hb

    # --- sending ------------------------------------------------------------------------------

    def command(self, command: int, *params: float, timeout: float = 2.0,
                target_system: int | None = None) -> Any:
        p = list(params) + [0.0] * (7 - len(params))
        ts = self.target if target_system is None else target_system
        mark = len(self.log)
        self.conn.mav.command_long_send(ts, 1, command, 0, *p)
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, timeout=timeout)
        ack.sent_index = mark
        return ack

    def arm(self) -> Any:
        return self.command(400, 1)

    def set_mode_px4(self, main: int, sub: int = 0) -> Any:
        return self.command(176, 1, main, sub)

    def setpoint(self, mask: int = ACCEL_ONLY, pos: tuple[float, float, float] = (0, 0, 0),
                 vel: tuple[float, float, float] = (0, 0, 0),
                 acc: tuple[float, float, float] = (0, 0, 0), frame: int = 1,
                 yaw: float = 0.0, yaw_rate: float = 0.0, target_system: int | None = None,
                 ) -> None:
        ts = self.target if target_system is None else target_system
        self.conn.mav.set_position_target_local_ned_send(
            0, ts, 1, frame, mask, *pos, *vel, *acc, yaw, yaw_rate
        )

    def stream(self, seconds: float, rate: float = 50.0, **setpoint: Any) -> None:
        """Stream one setpoint at ``rate`` Hz for ``seconds`` of simulated time."""
        period = 1.0 / rate
        end = self.swarm.sim_time + seconds
        while self.swarm.sim_time < end - 1e-9:
            self.setpoint(**setpoint)
            self.pump(min(period, end - self.swarm.sim_time))

    def heartbeat_modes(self) -> list[tuple[float, int, bool]]:
        """(sim time, custom_mode, armed) of every heartbeat received."""
        return [(t, m.custom_mode, bool(m.base_mode & 128)) for t, m in self.log
                if m.get_type() == "HEARTBEAT"]


def offboard_airborne(gcs: Gcs, climb: float = 2.0) -> None:
    """Arm, start OFFBOARD with acceleration setpoints and climb ``climb`` m, then hover.

    Up at 2 m/s^2 for 1 s then down at 2 m/s^2 for 1 s: 2 m higher, at rest (exactly, in the
    mock's exact integration of a held command).
    """
    gcs.connect()
    gcs.stream(0.3, acc=(0, 0, 0))
    assert gcs.arm().result == 0
    assert gcs.set_mode_px4(6).result == 0
    a = climb / 1.0
    gcs.stream(1.0, acc=(0, 0, -a))
    gcs.stream(1.0, acc=(0, 0, a))
    gcs.stream(0.1, acc=(0, 0, 0))


def wall_wait(pred: Callable[[], bool], timeout: float, step: float = 0.02) -> bool:
    """Wait on the wall clock (for started swarms only); generous timeouts only."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


def approx(a: float, b: float, rel: float = 0.0, abs_: float = 0.0) -> bool:
    return math.isclose(a, b, rel_tol=rel, abs_tol=abs_)
