"""Aircraft the vehicles report (ADSB_VEHICLE) as obstacles in the mission frame.

:func:`adsb_obstacle` places one report as PX4 and ArduPilot read it; :func:`with_adsb` adds the
newest report of every aircraft the links heard to the mission's obstacles at one tick,
forgetting stale ones.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from gcs_ptpf.core.law import Obstacles
from gcs_ptpf.frames import Geodetic, enu_from_geodetic
from gcs_ptpf.mavlink.link import VehicleLink
from gcs_ptpf.mission import Mission

#: ADSB_VEHICLE flags (MAVLink common.xml ADSB_FLAGS)
ADSB_VALID_COORDS, ADSB_VALID_ALTITUDE, ADSB_VALID_HEADING, ADSB_VALID_VELOCITY = 1, 2, 4, 8
ADSB_VERTICAL_VELOCITY_VALID = 128
#: ADSB_ALTITUDE_TYPE_PRESSURE_QNH: a barometric altitude on the local QNH; against the
#: mission's GNSS altitudes it is off by the QNH error (~8 m per hPa): the obstacle's radius
#: grows by this margin
ADSB_ALTITUDE_PRESSURE_QNH = 0
ADSB_BARO_MARGIN = 15.0


def adsb_obstacle(msg: Any, origin: Any, radius: float
                  ) -> tuple[list[float], list[float], float] | None:
    """(position, velocity) in the mission ENU frame and the radius of one ADSB_VEHICLE report,
    or None if it cannot be placed.

    As PX4 (AdsbConflict) and ArduPilot (AP_Avoidance) read it: no valid coordinates or no
    valid altitude, no obstacle; heading and horizontal speed only if both are flagged valid
    (else 0); ``ver_velocity`` (cm/s, positive *up*) only if VERTICAL_VELOCITY_VALID (else 0);
    ``altitude`` (mm above mean sea level) from GNSS as it is, a QNH pressure altitude with
    ADSB_BARO_MARGIN more radius."""
    try:
        flags = int(msg.flags)
        if not (flags & ADSB_VALID_COORDS and flags & ADSB_VALID_ALTITUDE):
            return None
        g = Geodetic(msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude * 1e-3)
        p = [float(x) for x in enu_from_geodetic(g.lat, g.lon, g.alt, origin)]
        ve = vn = vu = 0.0
        if flags & ADSB_VALID_HEADING and flags & ADSB_VALID_VELOCITY:
            hd = math.radians(msg.heading * 1e-2)  # cdeg from true north, clockwise
            sp = msg.hor_velocity * 1e-2
            ve, vn = sp * math.sin(hd), sp * math.cos(hd)
        if flags & ADSB_VERTICAL_VELOCITY_VALID:
            vu = msg.ver_velocity * 1e-2  # positive up: ENU's up
        r = radius + (ADSB_BARO_MARGIN if int(msg.altitude_type) == ADSB_ALTITUDE_PRESSURE_QNH else 0.0)
    except (ValueError, TypeError, AttributeError, OverflowError):
        return None
    v = [ve, vn, vu]
    if not all(map(math.isfinite, p + v)):
        return None
    return p, v, r


def with_adsb(obs: Obstacles | None, links: list[VehicleLink], mission: Mission, speedup: float
              ) -> Obstacles | None:
    """The mission's obstacles plus the aircraft the vehicles report (ADSB_VEHICLE), each
    from its newest report; a report older than ``flight.adsb_timeout`` (its age here plus
    its own ``tslc``) is dropped for good; invalid ones are never used (:func:`adsb_obstacle`)."""
    fl = mission.flight
    if not fl.adsb_obstacles:
        return obs
    now = time.monotonic()
    newest: dict[int, tuple[float, Any]] = {}
    for link in links:
        for icao, (when, msg) in list(link.adsb.items()):
            age = (now - when) * speedup
            if age + float(getattr(msg, "tslc", 0) or 0) > fl.adsb_timeout:
                del link.adsb[icao]  # stale: forgotten, not kept forever
                continue
            if icao not in newest or when > newest[icao][0]:
                newest[icao] = (when, msg)
    pos, vel, rad = [], [], []
    for _when, msg in newest.values():
        o = adsb_obstacle(msg, mission.origin, fl.adsb_radius)
        if o is not None:
            pos.append(o[0])
            vel.append(o[1])
            rad.append(o[2])
    if not pos:
        return obs
    r = np.array(rad)
    if obs is None:
        return Obstacles(np.array(pos), np.array(vel), r)
    return obs.with_spheres(pos, vel, r)  # keeps the mission's cylinders cylinders
