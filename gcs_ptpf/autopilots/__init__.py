"""Autopilot firmwares behind one interface, in a registry keyed by MAV_AUTOPILOT.

``for_heartbeat(hb.autopilot)`` or ``by_name("px4")`` gives the vehicle's
:class:`~gcs_ptpf.autopilots.base.Autopilot`; the live loop asks it, never which firmware it is.
Adding one: a module with an ``Autopilot`` subclass and a ``register`` line below
(docs/how-to-add.md, "Add an autopilot").
"""

import gcs_ptpf.mavlink  # noqa: F401  (MAVLink 2 selected before pymavlink loads, on first use)
from gcs_ptpf.autopilots.ardupilot import ArduCopter
from gcs_ptpf.autopilots.base import Autopilot, ModeRequest, generic_mode_name
from gcs_ptpf.autopilots.errors import (
    HandshakeError,
    HandshakeFailedError,
    HandshakeResult,
    UnknownAutopilotError,
)
from gcs_ptpf.autopilots.px4 import Px4
from gcs_ptpf.autopilots.registry import (
    autopilot_name,
    by_name,
    for_heartbeat,
    lookup,
    lookup_name,
    names,
    register,
    registered,
    supported,
    unregister,
)

# The registry: one line per autopilot, in the order messages and --autopilot list them.
PX4 = register(Px4())
ARDUPILOT = register(ArduCopter())

__all__ = [
    "ARDUPILOT", "PX4", "ArduCopter", "Autopilot", "HandshakeError", "HandshakeFailedError",
    "HandshakeResult", "ModeRequest", "Px4", "UnknownAutopilotError", "autopilot_name", "by_name",
    "for_heartbeat", "generic_mode_name", "lookup", "lookup_name", "names", "register",
    "registered", "supported", "unregister",
]
