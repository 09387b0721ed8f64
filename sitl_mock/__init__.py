"""sitl_mock: MAVLink mock vehicles that behave like PX4 (or ArduCopter) on the wire.

``MockSwarm`` runs N vehicles in one process with the mock's own vectorised vehicle model
(onboard cascade + airframe: ``sitl_mock.control``, ``sitl_mock.dynamics``; response profiles
``px4``, ``ardupilot``, ``ideal``: ``sitl_mock.response``), each its own MAVLink 2 endpoint on
loopback following PX4 SITL's port
convention; ``sitl-mock`` (``python -m sitl_mock``) is the command line. See ``docs/mock.md``.
"""

from sitl_mock.faults import LinkFaults
from sitl_mock.links import free_port_base
from sitl_mock.swarm import (
    ARDUPILOT_TCP_BASE,
    PX4_LISTEN_BASE,
    PX4_SEND_BASE,
    PX4_SITL_ORIGIN,
    MockSwarm,
    Truth,
    VehicleStatus,
)

__all__ = [
    "ARDUPILOT_TCP_BASE",
    "PX4_LISTEN_BASE",
    "PX4_SEND_BASE",
    "PX4_SITL_ORIGIN",
    "LinkFaults",
    "MockSwarm",
    "Truth",
    "VehicleStatus",
    "free_port_base",
]
