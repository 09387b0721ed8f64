"""Vehicle parameters as part of the mission: read, set where they differ, restore at the end.

A mission's design depends on the vehicle's own limits (ArduCopter's PSC_JERK_XY, ANGLE_MAX,
GUID_TIMEOUT; PX4's MPC_* gains, COM_OF_LOSS_T). ``[vehicles.params]`` names them per autopilot,
under the registered autopilot's name (:attr:`gcs_ptpf.autopilots.Autopilot.name`)::

    [vehicles.params.px4]
    COM_OF_LOSS_T = 0.5
    [vehicles.params.ardupilot]
    GUID_TIMEOUT = 0.5

Before anything is armed every vehicle's values are read (PARAM_REQUEST_READ), those that differ
are set (PARAM_SET) and confirmed by the PARAM_VALUE echo, and the old values are kept; a
vehicle that does not accept one (no answer, or a different value echoed) refuses the start,
naming it. After the flight the old values are put back the same way.

What differs per autopilot is the autopilot's (:mod:`gcs_ptpf.autopilots`): which section
applies, the offboard-loss parameters the start checks (``Autopilot.stall_params``), and how an
integer travels in PARAM_VALUE's float (``Autopilot.params_bytewise``, in the link).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from gcs_ptpf.autopilots import lookup_name
from gcs_ptpf.errors import StartupError
from gcs_ptpf.mavlink.link import VehicleLink

#: wall s for the answers of one round (read or set)
PARAM_ROUND_TIMEOUT = 5.0
#: wall s between repeats of an unanswered request
PARAM_RETRY = 0.5


@dataclass
class ParamChange:
    """One parameter set on one vehicle: what it was, what it is now."""

    vehicle: int  # 1-based
    name: str
    old: float
    new: float
    param_type: int


@dataclass
class ParamSession:
    """The changes made at start, to restore at the end."""

    changes: list[ParamChange] = field(default_factory=list)

    def as_events(self) -> list[dict[str, object]]:
        return [{"vehicle": c.vehicle, "name": c.name, "old": c.old, "new": c.new} for c in self.changes]


def wanted_for(link: VehicleLink, wanted: dict[str, dict[str, float]]) -> dict[str, float]:
    """The mission's ``[vehicles.params.<name>]`` for the link's autopilot ({} if none applies)."""
    ap = lookup_name(link.autopilot)
    return dict(wanted.get(ap.name, {})) if ap is not None else {}


def _same(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def _round(links: list[VehicleLink], want: list[dict[str, float]], send: Callable[[VehicleLink, str], None],
           done: Callable[[VehicleLink, str], bool], pump: Callable[[float], None],
           stopped: Callable[[], bool]) -> list[tuple[VehicleLink, str]]:
    """Repeat ``send`` for every (link, name) until ``done`` or the round's timeout; the misses."""
    deadline = time.monotonic() + PARAM_ROUND_TIMEOUT
    last = -math.inf
    while not stopped():
        now = time.monotonic()
        todo = [(lk, n) for lk, names in zip(links, want, strict=True) for n in names if not done(lk, n)]
        if not todo or now > deadline:
            return todo
        if now - last >= PARAM_RETRY:
            last = now
            for lk, n in todo:
                send(lk, n)
        pump(0.05)
    return []


def apply_params(links: list[VehicleLink], wanted: dict[str, dict[str, float]],
                 pump: Callable[[float], None], stopped: Callable[[], bool]) -> ParamSession:
    """Read, then set where different, the mission's parameters on every vehicle (module doc)."""
    per = [wanted_for(lk, wanted) for lk in links]
    session = ParamSession()
    if not any(per):
        return session
    for lk, names in zip(links, per, strict=True):
        for n in names:
            lk.params.pop(n, None)
    missing = _round(links, per, lambda lk, n: lk.request_param(n), lambda lk, n: lk.param(n) is not None,
                     pump, stopped)
    if missing:
        raise StartupError("; ".join(f"vehicle {lk.index + 1} (system {lk.sysid}): no PARAM_VALUE for "
                                     f"{n} (vehicles.params.{lk.autopilot}): the vehicle does not have it"
                                     for lk, n in missing))
    to_set: list[dict[str, float]] = []
    for lk, names in zip(links, per, strict=True):
        diff = {}
        for n, v in names.items():
            old = lk.param(n)
            assert old is not None
            if not _same(old, v):
                diff[n] = v
                session.changes.append(ParamChange(lk.index + 1, n, old, v, lk.params[n][1]))
        to_set.append(diff)
    _set_all(links, to_set, pump, stopped, "vehicles.params")
    return session


def _set_all(links: list[VehicleLink], values: list[dict[str, float]], pump: Callable[[float], None],
             stopped: Callable[[], bool], what: str) -> None:
    types = {(lk.index, n): lk.params[n][1] for lk, vs in zip(links, values, strict=True) for n in vs
             if n in lk.params}
    sent_at: dict[tuple[int, str], float] = {}

    def send(lk: VehicleLink, n: str) -> None:
        sent_at[(lk.index, n)] = time.monotonic()
        lk.set_param(n, values[lk.index][n], types.get((lk.index, n), 9))

    def done(lk: VehicleLink, n: str) -> bool:
        rec = lk.params.get(n)
        got = lk.param(n)
        return (rec is not None and got is not None and rec[2] >= sent_at.get((lk.index, n), math.inf)
                and _same(got, values[lk.index][n]))

    by_index = [values[i] for i in range(len(links))]
    missing = _round(links, by_index, send, done, pump, stopped)
    if missing:
        raise StartupError("; ".join(f"vehicle {lk.index + 1} (system {lk.sysid}) did not accept {n} = "
                                     f"{values[lk.index][n]:g} ({what}): its PARAM_VALUE says "
                                     f"{lk.param(n)}" for lk, n in missing))


def restore_params(links: list[VehicleLink], session: ParamSession,
                   pump: Callable[[float], None]) -> list[str]:
    """Put the old values back; returns what could not be restored (never raises: it runs at the end)."""
    if not session.changes:
        return []
    values: list[dict[str, float]] = [{} for _ in links]
    for c in session.changes:
        values[c.vehicle - 1][c.name] = c.old
    try:
        _set_all(links, values, pump, lambda: False, "restoring")
    except StartupError as exc:
        return [str(exc)]
    return []
