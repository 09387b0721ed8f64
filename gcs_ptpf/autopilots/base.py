"""The :class:`Autopilot` interface: everything that differs between autopilot firmwares.

The live loop never asks *which* autopilot a vehicle runs; it asks the vehicle's
:class:`Autopilot` (found in :mod:`gcs_ptpf.autopilots.registry` from the HEARTBEAT's
``autopilot`` field, MAV_AUTOPILOT) what to do: the handshake's steps in order, the mode to fly
in and how to ask for it, how to hold and land, how a heartbeat's ``custom_mode`` reads, which
parameters bound the offboard-loss stall, and the setpoint and parameter quirks. One module per
autopilot (:mod:`~gcs_ptpf.autopilots.px4`, :mod:`~gcs_ptpf.autopilots.ardupilot`), each
registered once (docs/how-to-add.md, "Add an autopilot").

Nothing here imports pymavlink at import time (the mission parser reads the registry's names, and
loading pymavlink costs ~0.4 s): mode tables are read from pymavlink on first use.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

#: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: DO_SET_MODE's param1 and a heartbeat's base_mode bit
CUSTOM_MODE_ENABLED = 1.0
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 0x01

#: The handshake's step vocabulary (what :class:`gcs_ptpf.live.session.VehicleSession` can do):
#: ``stream`` setpoints for flight.stream_before_offboard s; ``arm``; ``mode`` (DO_SET_MODE to
#: :meth:`Autopilot.control_mode`); ``confirm`` (a heartbeat shows it); ``takeoff``
#: (MAV_CMD_NAV_TAKEOFF to flight.takeoff_height); ``climb`` (until 90 % of it).
START_STEPS = frozenset({"stream", "arm", "mode", "confirm", "takeoff", "climb"})


@dataclass(frozen=True)
class ModeRequest:
    """A mode to ask for: DO_SET_MODE params and how to recognise it in a heartbeat."""

    name: str
    params: tuple[float, ...]
    custom_mode: int  # the heartbeat's custom_mode once it is active


def generic_mode_name(base_mode: int, custom_mode: int) -> str:
    """A mode no autopilot table names: ``Mode(0x..)`` without a custom mode, else ``Mode(n)``
    (pymavlink's ``mode_string_v10`` spelling)."""
    if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return f"Mode(0x{base_mode:02x})"
    return f"Mode({custom_mode})"


class Autopilot(ABC):
    """One autopilot firmware's quirks, behind one interface (module doc).

    Subclasses set the class attributes and implement the abstract methods; instances are
    stateless (one per autopilot, shared by every vehicle that runs it).
    """

    #: the registry key: HEARTBEAT.autopilot (MAV_AUTOPILOT, MAVLink common.xml)
    mav_autopilot: ClassVar[int]
    #: the mission's and CLI's spelling: ``[[vehicle]] autopilot``, ``[vehicles.params.<name>]``,
    #: ``--autopilot``; also what :attr:`VehicleLink.autopilot` says
    name: ClassVar[str]
    #: how messages name it ("PX4", "ArduPilot")
    label: ClassVar[str]
    #: the handshake in a few words, for the start-up progress line
    start_summary: ClassVar[str] = ""
    #: the offboard-loss timeout parameter first (s, checked against flight.max_stall), then
    #: parameters recorded with it (what the vehicle does then); () if it has none
    stall_params: ClassVar[tuple[str, ...]] = ()
    #: setpoint quirk: the handshake steps during which setpoints must already stream (PX4
    #: refuses OFFBOARD without a stream); the loop streams zero acceleration in them
    streams_during: ClassVar[frozenset[str]] = frozenset()
    #: parameter quirk: integer PARAM_VALUEs carry their bits in the float (MAVLink's bytewise
    #: convention, PX4) rather than the number cast to float (ArduPilot)
    params_bytewise: ClassVar[bool] = False

    @abstractmethod
    def mode_name(self, mav_type: int, base_mode: int, custom_mode: int) -> str:
        """A readable mode name from the HEARTBEAT fields (MAV_TYPE, base_mode, custom_mode)."""

    @abstractmethod
    def control_mode(self) -> ModeRequest:
        """The mode the mission is flown in (PX4 OFFBOARD, ArduPilot GUIDED)."""

    @abstractmethod
    def hold_modes(self, hold: str = "position") -> tuple[ModeRequest, ...]:
        """The modes that stop a vehicle where it is, in order (flight.hold: "position" or
        "loiter"); the last one is confirmed by a heartbeat."""

    @abstractmethod
    def land_mode(self) -> ModeRequest:
        """The mode that lands (after the hold modes, with flight.end_action = "land")."""

    @abstractmethod
    def start_steps(self, autopilot_takeoff: bool) -> tuple[str, ...]:
        """The handshake's steps in order (:data:`START_STEPS`); ``autopilot_takeoff`` is
        flight.takeoff = "autopilot" (the autopilot lifts off, not the law)."""

    def is_active(self, custom_mode: int, mode: ModeRequest) -> bool:
        """Does a heartbeat's ``custom_mode`` show ``mode``?"""
        return custom_mode == mode.custom_mode

    def stop_modes(self, hold: str = "position", land: bool = False) -> tuple[ModeRequest, ...]:
        """Every mode of the stop, in order: the hold modes, then LAND if ``land``."""
        return self.hold_modes(hold) + ((self.land_mode(),) if land else ())

    def streams_in(self, phase: str) -> bool:
        """Should the loop stream setpoints to a vehicle in handshake step ``phase``?"""
        return phase in self.streams_during

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} (MAV_AUTOPILOT {self.mav_autopilot})>"
