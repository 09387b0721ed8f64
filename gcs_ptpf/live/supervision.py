"""Supervision: which vehicles stay in the loop, and why one leaves it.

Each tick the loop checks every vehicle it answers (:func:`vehicle_faults`): telemetry older
than flight.telemetry_timeout, outside the geofence, or a non-finite command takes it out of the
loop (:func:`leave_loop`; the runner then stops it and repairs the graph). Before anything is
armed, :func:`stall_problem` refuses a vehicle whose offboard-loss timeout (its autopilot's
``stall_params``, gcs_ptpf.autopilots) would let it fly its last command longer than
flight.max_stall.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray


@dataclass
class VehicleHealth:
    active: bool = True
    reason: str = ""
    lost_at: float | None = None  # mission s of the tick it left the loop
    #: mission-frame ENU position it was last known at (None: an axis that was not finite)
    position: list[float | None] | None = None
    last_sample_t: float | None = None  # mission s of its last telemetry sample then


def vehicle_faults(P: NDArray, age: NDArray, nonfinite: NDArray, timeout: float, lo: NDArray,
                   hi: NDArray) -> list[tuple[int, str]]:
    """(row, reason) of each vehicle of a batch (states ``P`` (k, 3), telemetry ages ``age``
    (k,) mission s) that must leave the loop: telemetry lost, then geofence, then a non-finite
    command, in that order. The checks vectorised; the reasons per vehicle."""
    fence = np.less(P, lo).any(axis=1) | np.greater(P, hi).any(axis=1)
    suspect = (age > timeout) | fence | nonfinite
    out = []
    for r in np.flatnonzero(suspect).tolist():
        if age[r] > timeout:
            reason = f"telemetry lost ({age[r]:.2f} s old > {timeout:g} s)"
        elif fence[r]:
            reason = f"left the geofence at {np.round(P[r], 2).tolist()}"
        else:
            reason = "non-finite command"
        out.append((r, reason))
    return out


def leave_loop(hl: VehicleHealth, reason: str, t: float, position: NDArray | None = None,
               age: float = 0.0) -> None:
    """Record that a vehicle left the loop at tick ``t`` (mission s), last known at
    ``position`` (mission ENU) on a sample ``age`` mission s old."""
    hl.active, hl.reason, hl.lost_at = False, reason, t
    if position is not None:
        hl.position = [round(float(x), 3) if math.isfinite(x) else None for x in position]
    hl.last_sample_t = round(t - age, 3) if math.isfinite(age) else None


def stall_problem(who: str, name: str, value: float | None, max_stall: float, timeout: float,
                  saw_signed: bool) -> str | None:
    """Why vehicle ``who`` may not fly with offboard-loss timeout ``name`` = ``value`` s (None if
    it did not answer within ``timeout`` wall s), or None if it may."""
    if value is None:
        hint = ("; its frames are signed and it refuses our unsigned requests: give "
                "flight.signing_key or --signing-key" if saw_signed else
                " (flight.max_stall = inf flies unchecked)")
        return (f"{who}: no PARAM_VALUE for {name} within {timeout:g} s, so "
                f"its offboard-loss stall cannot be bounded{hint}")
    if not value <= max_stall:
        return (f"{who}: {name} = {value:g} s exceeds flight.max_stall = {max_stall:g} s "
                f"(it would fly its last command that long if the ground station stalled); "
                f"set {name} <= {max_stall:g} on the vehicle or raise flight.max_stall")
    return None
