"""Typed results of talking to an autopilot (MAVSDK style: ``OffboardError(result, origin)``).

A :class:`HandshakeError` says *what* went wrong (:class:`HandshakeResult`, which the session and
the supervisor act on: retry, wait or give up) and *where* (``origin``: the step, e.g. ``arm``
or ``mode OFFBOARD``); its text is one line naming the vehicle, what the CLI prints. An
:class:`UnknownAutopilotError` is a heartbeat (or a name) no registered autopilot claims.
Both are :class:`~gcs_ptpf.errors.StartupError`: the CLI prints them without a traceback, exit 2.
"""

from __future__ import annotations

from enum import Enum

from gcs_ptpf.errors import StartupError


class HandshakeResult(Enum):
    """Why a handshake or stop step failed (or how a COMMAND_ACK is to be taken)."""

    #: MAV_RESULT refusals: final, the step fails at once
    DENIED = "DENIED"
    UNSUPPORTED = "UNSUPPORTED"
    FAILED = "FAILED"
    CANCELLED = "CANCELLED"
    #: MAV_RESULT_TEMPORARILY_REJECTED: retried (the step fails once the retries are spent)
    TEMPORARILY_REJECTED = "TEMPORARILY_REJECTED"
    #: MAV_RESULT_IN_PROGRESS: wait for the final ACK
    IN_PROGRESS = "IN_PROGRESS"
    #: retries spent without a final answer (no ACK, or only temporary ones)
    NO_ACK = "NO_ACK"
    #: a MAV_RESULT this bridge does not act on: retried like a missing ACK
    OTHER = "OTHER"
    #: the command was acknowledged but no heartbeat showed the mode in time
    MODE_NOT_CONFIRMED = "MODE_NOT_CONFIRMED"
    #: the vehicle did not reach the take-off height in time
    CLIMB_TIMEOUT = "CLIMB_TIMEOUT"

    @classmethod
    def from_mav_result(cls, value: int) -> HandshakeResult | None:
        """A COMMAND_ACK's result: None for ACCEPTED, else what to do about it."""
        return _BY_MAV_RESULT.get(int(value), cls.OTHER) if value != 0 else None

    @property
    def final(self) -> bool:
        """A refusal: retrying cannot help."""
        return self in (HandshakeResult.DENIED, HandshakeResult.UNSUPPORTED, HandshakeResult.FAILED,
                        HandshakeResult.CANCELLED)


#: MAV_RESULT (common.xml) -> result; a test checks the numbers against pymavlink's dialect
_BY_MAV_RESULT = {1: HandshakeResult.TEMPORARILY_REJECTED, 2: HandshakeResult.DENIED,
                  3: HandshakeResult.UNSUPPORTED, 4: HandshakeResult.FAILED,
                  5: HandshakeResult.IN_PROGRESS, 6: HandshakeResult.CANCELLED}


class HandshakeError(StartupError):
    """One vehicle's step failed: ``result`` (what), ``origin`` (which step), ``vehicle`` /
    ``sysid`` (who) and ``reason`` (the human sentence); ``str()`` is one line."""

    def __init__(self, result: HandshakeResult, origin: str, reason: str, vehicle: int | None = None,
                 sysid: int | None = None) -> None:
        self.result, self.origin, self.reason = result, origin, reason
        self.vehicle, self.sysid = vehicle, sysid
        who = "" if vehicle is None else f"vehicle {vehicle} (system {sysid}): "
        super().__init__(f"{who}{reason}")

    def for_vehicle(self, vehicle: int, sysid: int) -> HandshakeError:
        """The same error, naming the vehicle (1-based) and its system id."""
        return HandshakeError(self.result, self.origin, self.reason, vehicle, sysid)


class HandshakeFailedError(StartupError):
    """The start-up handshake failed for one or more vehicles: ``errors`` each, in one line."""

    def __init__(self, errors: list[HandshakeError]) -> None:
        self.errors = list(errors)
        super().__init__("; ".join(str(e) for e in self.errors))


class UnknownAutopilotError(StartupError, ValueError):
    """No registered autopilot for ``value`` (a MAV_AUTOPILOT number, or a name); ``origin`` names
    who said it (e.g. ``vehicle 3 (system 3 on udpin:...)``). One line, naming what is flown."""

    def __init__(self, value: int | str, origin: str, supported: str, described: str) -> None:
        self.value, self.origin = value, origin
        if isinstance(value, int):
            text = (f"{origin}: its heartbeat says autopilot {described}; this bridge flies "
                    f"{supported} only (set [[vehicle]] autopilot or --autopilot if the heartbeat "
                    "is wrong)")
        else:
            text = f"{origin}: unsupported autopilot {value!r}: this bridge flies {supported}"
        super().__init__(text)
