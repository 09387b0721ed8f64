"""Snapshots of a swarm for tests and the status line: ground truth and one vehicle's state."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.frames import Geodetic


@dataclass(frozen=True)
class Truth:
    """A consistent snapshot of the swarm's ground truth (ENU mission frame)."""

    t: float
    positions: NDArray[np.float64]
    velocities: NDArray[np.float64]
    accelerations: NDArray[np.float64]  # applied by the airframe (thrust - g), no drag/disturbance


@dataclass(frozen=True)
class VehicleStatus:
    """A snapshot of one vehicle, for tests and the status line."""

    index: int
    sysid: int
    autopilot: str
    mode: str
    custom_mode: int
    armed: bool
    behaviour: str
    phase: str
    landed_state: int
    position: NDArray[np.float64]  # ENU mission frame
    velocity: NDArray[np.float64]
    local_position: tuple[float, float, float]  # own local NED
    spawn: NDArray[np.float64]
    origin: Geodetic  # its GPS_GLOBAL_ORIGIN
    home: NDArray[np.float64]
    setpoint_age: float  # s since the last valid setpoint (inf: never)
    silenced: bool
    killed: bool
    listen_port: int | None
    send_port: int | None
    tcp_port: int | None
    link: dict[str, int]
    setpoints: dict[str, int]
    failsafes: int
    commands_unsupported: int

    @property
    def setpoints_accepted(self) -> int:
        return self.setpoints.get("accepted", 0)

    @property
    def setpoints_refused(self) -> int:
        return sum(v for k, v in self.setpoints.items() if k != "accepted")

    def line(self) -> str:
        """One status line: mode, armed state, local position, setpoint age, counters."""
        x, y, z = self.local_position
        age = "never" if math.isinf(self.setpoint_age) else f"{self.setpoint_age:5.2f}s"
        flags = " SILENCED" if self.silenced else (" KILLED" if self.killed else "")
        lk = self.link
        return (
            f"[{self.index:3d}] sys {self.sysid:3d} {self.autopilot:9s} {self.mode:9s} "
            f"{'ARMED   ' if self.armed else 'disarmed'} NED ({x:8.2f},{y:8.2f},{z:8.2f}) "
            f"sp-age {age} rx {lk['rx_messages']} bad {lk['rx_bad']} unk {lk['rx_unknown']} "
            f"sp ok {self.setpoints_accepted} refused {self.setpoints_refused} "
            f"tx {lk['tx_messages']} lost {lk['tx_dropped_loss']}/{lk['rx_dropped_loss']}{flags}"
        )
