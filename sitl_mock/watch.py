"""Per-vehicle supervision inputs, vectorised (who must run now), and input counters."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from sitl_mock.mavdefs import SP_ACCEPTED


class WatchBank:
    """Per-vehicle supervision inputs, vectorised: which state machines must run this tick."""

    def __init__(self, count: int) -> None:
        self.last_sp = np.full(count, -np.inf)  # sim time of the last valid setpoint
        self.timeout_active = np.zeros(count, dtype=bool)  # a setpoint-loss timeout applies
        self.timeout = np.ones(count)  # that timeout (s): COM_OF_LOSS_T / GUID_TIMEOUT
        self.wake = np.full(count, np.inf)  # sim time of the next timer or poll
        self.on_ground = np.ones(count, dtype=bool)  # ground contact as last supervised

    def due(self, t: float, on_ground: NDArray[np.bool_]) -> NDArray[np.intp]:
        """Indices of vehicles whose state machine must run at time ``t``."""
        lost = self.timeout_active & (t - self.last_sp > self.timeout)
        return np.flatnonzero(lost | (on_ground != self.on_ground) | (self.wake <= t))


@dataclass
class VehicleCounters:
    """What happened to one vehicle's inputs (the link layer counts packets separately)."""

    setpoints: dict[str, int] = field(default_factory=dict)
    commands: int = 0
    commands_unsupported: int = 0
    failsafes: int = 0

    def count_setpoint(self, outcome: str) -> None:
        self.setpoints[outcome] = self.setpoints.get(outcome, 0) + 1

    @property
    def setpoints_accepted(self) -> int:
        return self.setpoints.get(SP_ACCEPTED, 0)

    @property
    def setpoints_refused(self) -> int:
        return sum(v for k, v in self.setpoints.items() if k != SP_ACCEPTED)

