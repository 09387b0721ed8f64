"""The autopilots this bridge flies, keyed by MAV_AUTOPILOT (the HEARTBEAT's ``autopilot``).

:func:`register` adds one (an instance of an :class:`~gcs_ptpf.autopilots.base.Autopilot`
subclass); :func:`for_heartbeat` / :func:`by_name` find it, or raise a typed
:class:`~gcs_ptpf.autopilots.errors.UnknownAutopilotError`; :func:`lookup` /
:func:`lookup_name` return None instead. The order of registration is the order of the names
(``--autopilot`` choices, messages).
"""

from __future__ import annotations

from gcs_ptpf.autopilots.base import Autopilot
from gcs_ptpf.autopilots.errors import UnknownAutopilotError

_BY_VALUE: dict[int, Autopilot] = {}
_BY_NAME: dict[str, Autopilot] = {}


def register(autopilot: Autopilot) -> Autopilot:
    """Add ``autopilot`` (its ``mav_autopilot`` and ``name`` must be new); returns it."""
    value, name = int(autopilot.mav_autopilot), autopilot.name
    if value in _BY_VALUE or name in _BY_NAME or name == "auto":
        raise ValueError(f"autopilot {name!r} (MAV_AUTOPILOT {value}) is already registered")
    _BY_VALUE[value] = autopilot
    _BY_NAME[name] = autopilot
    return autopilot


def unregister(name: str) -> None:
    """Remove the autopilot called ``name`` (tests register fakes and take them out again)."""
    ap = _BY_NAME.pop(name)
    del _BY_VALUE[int(ap.mav_autopilot)]


def registered() -> tuple[Autopilot, ...]:
    return tuple(_BY_VALUE.values())


def names() -> tuple[str, ...]:
    """The names a mission or ``--autopilot`` may give, in registration order."""
    return tuple(_BY_NAME)


def lookup(mav_autopilot: int) -> Autopilot | None:
    return _BY_VALUE.get(int(mav_autopilot))


def lookup_name(name: str | None) -> Autopilot | None:
    return _BY_NAME.get(name) if name is not None else None


def supported() -> str:
    """``PX4 (12) and ArduPilot (3)``: what is flown, for messages."""
    items = [f"{ap.label} ({ap.mav_autopilot})" for ap in _BY_VALUE.values()]
    return " and ".join(items) if len(items) <= 2 else ", ".join(items[:-1]) + " and " + items[-1]


def autopilot_name(value: int) -> str:
    """MAV_AUTOPILOT value as "MAV_AUTOPILOT_GENERIC (0)" (the number alone if unknown)."""
    try:
        from pymavlink.dialects.v20 import common

        return f"{common.enums['MAV_AUTOPILOT'][int(value)].name} ({int(value)})"
    except (KeyError, ValueError, TypeError):
        return str(value)


def for_heartbeat(mav_autopilot: int, origin: str = "heartbeat") -> Autopilot:
    """The autopilot a HEARTBEAT's ``autopilot`` field names; :class:`UnknownAutopilotError`
    (one line, ``origin`` first) if none is registered for it."""
    ap = lookup(mav_autopilot)
    if ap is None:
        raise UnknownAutopilotError(int(mav_autopilot), origin, supported(), autopilot_name(mav_autopilot))
    return ap


def by_name(name: str, origin: str = "autopilot") -> Autopilot:
    """The autopilot called ``name`` ("px4", "ardupilot"); :class:`UnknownAutopilotError` else."""
    ap = lookup_name(name)
    if ap is None:
        raise UnknownAutopilotError(str(name), origin, supported(), str(name))
    return ap
