"""MAVLink I/O at the edge: vehicle links, commands, setpoints, autopilot dialects.

Importing this package selects MAVLink 2 for pymavlink (PX4 and current ArduPilot speak it;
MAVLink 1 packets are still parsed), before :mod:`pymavlink.mavutil` is first imported.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
