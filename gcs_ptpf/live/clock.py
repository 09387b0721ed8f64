"""Mission time for the live loop.

The loop, the envelopes rho(t) and the reference P_d(t) run on *mission time*. Against real
vehicles that is the ground station's monotonic clock. Against sped-up mock vehicles it is the
vehicles' own simulated clock, read from the ``time_boot_ms`` of their telemetry, so a 10x demo
flies the same mission as a 1x flight, and a mock that falls behind the wall clock (a slow,
shared machine) slows the loop down with it instead of being commanded late.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class WallClock:
    """Mission time = monotonic wall time (scaled by ``speedup``, normally 1)."""

    def __init__(self, speedup: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.speedup = speedup
        self._clock = clock
        self._t0 = clock()

    def observe(self, time_boot_ms: int, wall: float) -> None:
        """Telemetry time stamps are not used by a wall clock."""

    def now(self) -> float:
        return (self._clock() - self._t0) * self.speedup

    def wall_at(self, t: float) -> float:
        """The wall time at which mission-clock time ``t`` is reached."""
        return self._t0 + t / self.speedup

    @property
    def ready(self) -> bool:
        return True


class VehicleClock:
    """Mission time = the reference vehicle's simulated clock, extrapolated between samples.

    ``observe`` takes each LOCAL_POSITION_NED ``time_boot_ms`` of the reference vehicle with its
    local receive time; between samples time advances at ``speedup`` x wall, for at most
    ``max_extrapolation`` s. Monotonic: a late sample can slow the clock but never move it back.

    A slow vehicle clock (a mock behind the wall clock) slows mission time with it; no sample at
    all for ``stall_limit`` wall seconds is not a slow clock but silence (every vehicle's radio
    dead): mission time then runs on at ``speedup`` x wall, or a swarm that went silent all at
    once would freeze the loop with it and never be reported lost.
    """

    def __init__(self, speedup: float, clock: Callable[[], float] = time.monotonic,
                 max_extrapolation: float = 0.05, stall_limit: float = 1.0) -> None:
        self.speedup = speedup
        self.max_extrapolation = max_extrapolation
        self.stall_limit = stall_limit
        self._clock = clock
        self._tb: float | None = None
        self._wall = 0.0
        self._last = 0.0

    def observe(self, time_boot_ms: int, wall: float) -> None:
        tb = time_boot_ms * 1e-3
        if self._tb is None or tb >= self._tb:
            self._tb, self._wall = tb, wall

    @property
    def ready(self) -> bool:
        return self._tb is not None

    def now(self) -> float:
        if self._tb is None:
            return 0.0
        dt = self._clock() - self._wall
        ahead = min(dt * self.speedup, self.max_extrapolation)
        if dt > self.stall_limit:  # silence, not a slow clock (see class doc)
            ahead = self.max_extrapolation + (dt - self.stall_limit) * self.speedup
        # A stalled vehicle clock stalls mission time: never run ahead of it by more than a few
        # telemetry periods, and never go back.
        self._last = max(self._last, self._tb + ahead)
        return self._last

    def wall_at(self, t: float) -> float:
        if self._tb is None:
            return self._clock()
        a = t - self._tb
        if a <= self.max_extrapolation:
            return self._wall + a / self.speedup
        return self._wall + max(self.stall_limit, self.max_extrapolation / self.speedup) + (
            a - self.max_extrapolation) / self.speedup
