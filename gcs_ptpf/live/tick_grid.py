"""The tick grid: when each tick of mission time closes, locked to the telemetry's phase.

Tick ``t_k = k h`` answers the samples that arrive in ``(close - h, close]``, ``close = t0 +
phase + t_k`` on the mission clock. :class:`TickGrid` moves ``phase`` so that a tick's samples
arrive in the middle of its interval (docs/live-loop.md), and says how many ticks the loop is
behind after a stall (those are skipped, counted, never flown late).
"""

from __future__ import annotations

import math

import numpy as np

#: where in a tick's interval (close - h, close] its samples should arrive (periods before close)
PHASE_TARGET = 0.5
#: at most this many periods of grid shift per tick (mission time within 2 % of the clock's rate)
PHASE_STEP = 0.02
#: wall s a tick waits, after a vehicle's sample, for others arriving with it (latency bound)
GATHER = 0.001


class TickGrid:
    """The grid's phase (mission s) against the mission's start, for a tick period ``h``."""

    def __init__(self, h: float) -> None:
        self.h = h
        self.phase = 0.0  # mission s: the tick grid's offset, locked to the telemetry
        self.locked = False

    def close(self, t0: float, t_k: float) -> float:
        """Mission clock at which tick ``t_k`` closes (the mission started at clock ``t0``)."""
        return t0 + self.phase + t_k

    def ticks_behind(self, now: float, close: float) -> int:
        """Whole ticks the clock ``now`` is past ``close`` (>= 1 after a stall of the loop)."""
        return math.floor((now - close) / self.h + 1e-9)

    def error(self, close: float, arrivals: list[float], clock_now: float, wall_now: float,
              speedup: float) -> float | None:
        """Where this tick's samples arrived (their median, wall s), against the middle of its
        interval ``(close - h, close]`` (mission s): the grid should put the boundaries between
        ticks as far as possible from the samples, so that jitter never splits one tick's
        samples. None without samples."""
        if not arrivals:
            return None
        arrived = clock_now - (wall_now - float(np.median(arrivals))) * speedup
        return arrived - (close - PHASE_TARGET * self.h)

    def lock(self, err: float | None) -> None:
        """Move the tick grid towards the telemetry's phase: a tick's samples should arrive in the
        middle of its interval, PHASE_TARGET periods before it closes.

        The phase of the vehicles' sampling against the ground station's grid is arbitrary (and
        drifts with their clocks). With a boundary between two ticks right where the samples
        arrive, jitter would send some of a tick's samples to the next tick (their vehicles are
        then answered on the previous sample at the close). The first tick puts the grid on the
        telemetry's phase; every later tick moves it by a tenth of its phase error, at most
        PHASE_STEP periods: mission time never runs more than that fraction faster or slower
        than the clock, and a lone late sample barely moves it."""
        if err is None:
            return
        if not self.locked:
            self.phase += err
            self.locked = True
            return
        step = PHASE_STEP * self.h
        self.phase += min(step, max(-step, 0.1 * err))
