"""Telemetry: which messages each vehicle streams, when, and how each one is encoded.

Streams are scheduled in simulated time, per message id and per vehicle, in numpy arrays, so
finding the due vehicles is one comparison per stream however many vehicles there are. The
state that goes into a message (positions, velocities, geodetic coordinates, attitude) is
computed for all due vehicles at once; only the final packing and sending is per vehicle.

Vehicles are spread over ``PHASE_GROUPS`` phases of each stream period: real vehicles are not
phase-locked, and a thousand datagrams in the same microsecond would only exercise socket
buffers. The telemetry a vehicle reports is ground truth (no estimator noise or delay).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.frames import Geodetic, geodetic_from_enu
from sitl_mock import wire
from sitl_mock.control import G
from sitl_mock.mavdefs import GROUND_EPS
from sitl_mock.setpoints import Kin
from sitl_mock.vehicle import MockVehicle

# Message ids.
HEARTBEAT = 0
SYS_STATUS = 1
GPS_RAW_INT = 24
ATTITUDE = 30
LOCAL_POSITION_NED = 32
GLOBAL_POSITION_INT = 33
GPS_GLOBAL_ORIGIN = 49
POSITION_TARGET_LOCAL_NED = 85
AUTOPILOT_VERSION = 148
HOME_POSITION = 242
EXTENDED_SYS_STATE = 245

PHASE_GROUPS = 10

#: Default stream rates (Hz) besides LOCAL_POSITION_NED, whose rate is a swarm option.
#: PX4's onboard link streams more and faster; these keep 1000 vehicles affordable.
DEFAULT_RATES: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 1.0,
    EXTENDED_SYS_STATE: 1.0,
    GPS_RAW_INT: 1.0,
    ATTITUDE: 10.0,
    LOCAL_POSITION_NED: 50.0,
    GLOBAL_POSITION_INT: 5.0,
    POSITION_TARGET_LOCAL_NED: 5.0,
    GPS_GLOBAL_ORIGIN: 0.2,
    HOME_POSITION: 0.5,
}

#: Messages a vehicle can send on request (MAV_CMD_REQUEST_MESSAGE) besides the streams.
ON_REQUEST = {AUTOPILOT_VERSION}

_SENSORS = (
    1 | 2 | 4 | 8 | 32  # gyro, accel, mag, baro, GPS
    | 1024 | 2048 | 4096 | 8192 | 16384  # rate, attitude, yaw, altitude, position control
    | 32768  # motor outputs
    | 2097152  # AHRS
    | 33554432  # battery
)
_PREARM = 268435456


class StreamTable:
    """Per-vehicle stream intervals and due times (simulated seconds), vectorised."""

    def __init__(self, count: int, rates: dict[int, float], t0: float = 0.0) -> None:
        self.count = count
        self.ids = list(rates)
        self.row = {msgid: k for k, msgid in enumerate(self.ids)}
        self.default = np.array([_interval(rates[m]) for m in self.ids])
        self.interval = np.repeat(self.default[:, None], count, axis=1)
        phase = (np.arange(count) % PHASE_GROUPS) / PHASE_GROUPS
        finite = np.where(np.isfinite(self.interval), self.interval, 0.0)
        self.next_due = t0 + finite * phase[None, :]
        self.next_due[~np.isfinite(self.interval)] = np.inf
        self._next_min = self.next_due.min(axis=1)

    def next_time(self) -> float:
        return float(self._next_min.min()) if self.ids else math.inf

    def set_interval(self, i: int, msgid: int, interval: float | None, t: float) -> bool:
        """Set vehicle ``i``'s interval for ``msgid`` (s; None = default; inf = off)."""
        k = self.row.get(msgid)
        if k is None:
            return False
        iv = self.default[k] if interval is None else interval
        self.interval[k, i] = iv
        self.next_due[k, i] = t + iv if math.isfinite(iv) else math.inf
        self._next_min[k] = self.next_due[k].min()
        return True

    def get_interval(self, i: int, msgid: int) -> float | None:
        k = self.row.get(msgid)
        return None if k is None else float(self.interval[k, i])

    def due(self, t: float) -> Iterator[tuple[int, NDArray[np.intp]]]:
        """(msgid, vehicle indices) due at ``t``; advances their due times."""
        for k in np.flatnonzero(self._next_min <= t):
            nd = self.next_due[k]
            idx = np.flatnonzero(nd <= t)
            if idx.size:
                step = self.interval[k, idx]
                nxt = nd[idx] + step
                # After a stall, do not burst the missed messages: resume from now.
                late = nxt <= t
                nxt[late] = t + step[late]
                nd[idx] = nxt
            self._next_min[k] = nd.min()
            if idx.size:
                yield self.ids[k], idx


def _interval(rate: float) -> float:
    return 1.0 / rate if rate > 0 and math.isfinite(rate) else math.inf


class TelemetryEncoder:
    """Encodes the streamed and requested messages of a swarm's vehicles."""

    def __init__(
        self,
        vehicles: Sequence[MockVehicle],
        framers: Sequence[wire.Framer],
        geo_origin: Geodetic,
    ) -> None:
        self.vehicles = vehicles
        self.framers = framers
        self.geo_origin = geo_origin
        self.spawn = np.array([v.spawn for v in vehicles]).reshape(-1, 3)
        lat, lon, alt = geodetic_from_enu(self.spawn, geo_origin)
        self.spawn_geo = [
            Geodetic(float(a), float(b), float(c)) for a, b, c in zip(lat, lon, alt, strict=True)
        ]

    # --- streams ------------------------------------------------------------------------------

    def encode(
        self,
        msgid: int,
        idx: NDArray[np.intp],
        t: float,
        P: NDArray[np.float64],
        Q: NDArray[np.float64],
        A: NDArray[np.float64],
        yaw: NDArray[np.float64],
        yaw_rate: NDArray[np.float64],
    ) -> Iterator[tuple[int, bytes]]:
        """(vehicle index, frame) for message ``msgid`` of vehicles ``idx`` at time ``t``."""
        if msgid == LOCAL_POSITION_NED:
            yield from self._local_position(idx, t, P, Q)
        elif msgid == HEARTBEAT:
            for i in idx.tolist():
                yield i, self.heartbeat(i)
        elif msgid == ATTITUDE:
            yield from self._attitude(idx, t, A, yaw, yaw_rate)
        elif msgid == GLOBAL_POSITION_INT:
            yield from self._global_position(idx, t, P, Q, yaw)
        elif msgid == SYS_STATUS:
            for i in idx.tolist():
                yield i, self.framers[i].frame(
                    wire.SYS_STATUS, _SENSORS | _PREARM, _SENSORS | _PREARM, _SENSORS | _PREARM,
                    200, 16200, -1, 0, 0, 0, 0, 0, 0, 100, 0, 0, 0,
                )
        elif msgid == EXTENDED_SYS_STATE:
            for i in idx.tolist():
                yield i, self.framers[i].frame(
                    wire.EXTENDED_SYS_STATE, 0, self.vehicles[i].landed_state()
                )
        elif msgid == POSITION_TARGET_LOCAL_NED:
            for i in idx.tolist():
                v = self.vehicles[i]
                if v.echoes_target():
                    yield i, self.position_target(i, t, P, Q, yaw)
        elif msgid == GPS_GLOBAL_ORIGIN:
            for i in idx.tolist():
                yield i, self.gps_global_origin(i, t)
        elif msgid == HOME_POSITION:
            for i in idx.tolist():
                yield i, self.home_position(i, t)
        elif msgid == GPS_RAW_INT:
            yield from self._gps_raw(idx, t, P, Q, yaw)

    def encode_batch(
        self,
        msgid: int,
        idx: NDArray[np.intp],
        t: float,
        P: NDArray[np.float64],
        Q: NDArray[np.float64],
        A: NDArray[np.float64],
        yaw: NDArray[np.float64],
        yaw_rate: NDArray[np.float64],
    ) -> tuple[list[int], list[bytes]]:
        """:meth:`encode` as (vehicle indices, frames), the bulk streams packed in one loop
        (:func:`sitl_mock.wire.frames_for`); the same bytes."""
        il: list[int] = idx.tolist()
        if msgid == LOCAL_POSITION_NED:
            d = P[idx] - self.spawn[idx]
            q = Q[idx]
            rows = np.column_stack([d[:, 1], d[:, 0], 0.0 - d[:, 2], q[:, 1], q[:, 0],
                                    0.0 - q[:, 2]]).tolist()
            return il, wire.frames_for(wire.LOCAL_POSITION_NED, self.framers, il, rows,
                                       self._boot_ms(il, t))
        if msgid == ATTITUDE:
            roll, pitch = tilt_from_accel(A[idx], yaw[idx])
            zero = np.zeros(len(il))
            rows = np.column_stack([roll, pitch, yaw[idx], zero, zero, yaw_rate[idx]]).tolist()
            return il, wire.frames_for(wire.ATTITUDE, self.framers, il, rows,
                                       self._boot_ms(il, t))
        if msgid == GLOBAL_POSITION_INT:
            return il, wire.frames_for(wire.GLOBAL_POSITION_INT, self.framers, il,
                                       self._global_rows(idx, P, Q, yaw), self._boot_ms(il, t))
        pairs = list(self.encode(msgid, idx, t, P, Q, A, yaw, yaw_rate))
        return [i for i, _ in pairs], [b for _, b in pairs]

    def _boot_ms(self, il: list[int], t: float) -> list[int]:
        """time_boot_ms of vehicles ``il`` (:meth:`MockVehicle.time_boot_ms`, inlined)."""
        vs = self.vehicles
        return [int((t - vs[i].boot_time) * 1000.0) & 0xFFFFFFFF for i in il]

    def _global_rows(
        self, idx: NDArray[np.intp], P: NDArray, Q: NDArray, yaw: NDArray
    ) -> list[list[int]]:
        """GLOBAL_POSITION_INT fields after time_boot_ms: lat lon alt rel_alt vx vy vz hdg."""
        lat, lon, alt = geodetic_from_enu(P[idx], self.geo_origin)
        q = np.clip(np.rint(Q[idx] * 100.0), -32767, 32767).astype(np.int64)
        hdg = (np.rint(np.degrees(yaw[idx]) * 100.0).astype(np.int64)) % 36000
        home_z = np.array([self.vehicles[i].home[2] for i in idx.tolist()])
        rel = np.rint((P[idx, 2] - home_z) * 1000.0).astype(np.int64)
        rows: list[list[int]] = np.column_stack([
            np.rint(lat * 1e7).astype(np.int64), np.rint(lon * 1e7).astype(np.int64),
            np.rint(alt * 1e3).astype(np.int64), rel, q[:, 1], q[:, 0], -q[:, 2], hdg,
        ]).tolist()
        return rows

    def _local_position(
        self, idx: NDArray[np.intp], t: float, P: NDArray, Q: NDArray
    ) -> Iterator[tuple[int, bytes]]:
        d = P[idx] - self.spawn[idx]
        q = Q[idx]
        # Local NED: x = north = ENU y, y = east = ENU x, z = -up.
        rows = np.column_stack([d[:, 1], d[:, 0], 0.0 - d[:, 2], q[:, 1], q[:, 0], 0.0 - q[:, 2]])
        rows = rows.tolist()  # (0.0 - x: no negative zeros on the wire)
        for i, r in zip(idx.tolist(), rows, strict=True):
            yield i, self.framers[i].frame(
                wire.LOCAL_POSITION_NED, self.vehicles[i].time_boot_ms(t), *r
            )

    def _attitude(
        self, idx: NDArray[np.intp], t: float, A: NDArray, yaw: NDArray, yaw_rate: NDArray
    ) -> Iterator[tuple[int, bytes]]:
        roll, pitch = tilt_from_accel(A[idx], yaw[idx])
        rows = np.column_stack([roll, pitch, yaw[idx], yaw_rate[idx]]).tolist()
        for i, (r, p, y, yr) in zip(idx.tolist(), rows, strict=True):
            yield i, self.framers[i].frame(
                wire.ATTITUDE, self.vehicles[i].time_boot_ms(t), r, p, y, 0.0, 0.0, yr
            )

    def _global_position(
        self, idx: NDArray[np.intp], t: float, P: NDArray, Q: NDArray, yaw: NDArray
    ) -> Iterator[tuple[int, bytes]]:
        lat, lon, alt = geodetic_from_enu(P[idx], self.geo_origin)
        q = np.clip(np.rint(Q[idx] * 100.0), -32767, 32767).astype(np.int64)
        hdg = (np.rint(np.degrees(yaw[idx]) * 100.0).astype(np.int64)) % 36000
        home_z = np.array([self.vehicles[i].home[2] for i in idx.tolist()])
        rel = np.rint((P[idx, 2] - home_z) * 1000.0).astype(np.int64)
        cols = zip(
            idx.tolist(), np.rint(lat * 1e7).astype(np.int64).tolist(),
            np.rint(lon * 1e7).astype(np.int64).tolist(),
            np.rint(alt * 1e3).astype(np.int64).tolist(), rel.tolist(),
            q[:, 1].tolist(), q[:, 0].tolist(), (-q[:, 2]).tolist(), hdg.tolist(),
            strict=True,
        )
        for i, la, lo, al, re, vn, ve, vd, h in cols:
            yield i, self.framers[i].frame(
                wire.GLOBAL_POSITION_INT, self.vehicles[i].time_boot_ms(t),
                la, lo, al, re, vn, ve, vd, h,
            )

    def _gps_raw(
        self, idx: NDArray[np.intp], t: float, P: NDArray, Q: NDArray, yaw: NDArray
    ) -> Iterator[tuple[int, bytes]]:
        lat, lon, alt = geodetic_from_enu(P[idx], self.geo_origin)
        speed = np.hypot(Q[idx, 0], Q[idx, 1])
        cog = (np.degrees(np.arctan2(Q[idx, 0], Q[idx, 1])) * 100.0) % 36000
        for k, i in enumerate(idx.tolist()):
            f = self.framers[i]
            msg = f.mav.gps_raw_int_encode(
                int(t * 1e6), 3, round(lat[k] * 1e7), round(lon[k] * 1e7), round(alt[k] * 1e3),
                80, 120, round(speed[k] * 100.0), round(cog[k]) % 36000, 12,
            )
            yield i, f.encode(msg)

    # --- single messages ------------------------------------------------------------------

    def heartbeat(self, i: int) -> bytes:
        v = self.vehicles[i]
        return self.framers[i].frame(
            wire.HEARTBEAT, v.custom_mode(), v.mav_type, v.autopilot_type, v.base_mode(),
            v.system_status(), 3,
        )

    def position_target(
        self, i: int, t: float, P: NDArray, Q: NDArray, yaw: NDArray
    ) -> bytes:
        v = self.vehicles[i]
        kin = Kin(P[i], Q[i], bool(P[i, 2] <= GROUND_EPS), float(yaw[i]))
        mask, vals = v.target_echo(kin)
        return self.framers[i].frame(
            wire.POSITION_TARGET_LOCAL_NED, v.time_boot_ms(t), *vals, mask, 1
        )

    def gps_global_origin(self, i: int, t: float) -> bytes:
        lat, lon, alt = self.spawn_geo[i].to_mavlink()
        f = self.framers[i]
        return f.encode(f.mav.gps_global_origin_encode(lat, lon, alt, int(t * 1e6)))

    def home_position(self, i: int, t: float) -> bytes:
        v = self.vehicles[i]
        h = v.home
        lat, lon, alt = geodetic_from_enu(h, self.geo_origin)
        x, y, z = v.local_from_world(h)
        f = self.framers[i]
        return f.encode(f.mav.home_position_encode(
            round(float(lat) * 1e7), round(float(lon) * 1e7), round(float(alt) * 1e3),
            x, y, z, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, int(t * 1e6),
        ))

    def autopilot_version(self, i: int) -> bytes:
        v = self.vehicles[i]
        f = self.framers[i]
        return f.encode(f.mav.autopilot_version_encode(
            v.capabilities(), v.flight_sw_version(), 0, 0, 0,
            (0,) * 8, (0,) * 8, (0,) * 8, 0, 0, 0x4D4F434B0000 + v.sysid,
        ))


def tilt_from_accel(
    A: NDArray[np.float64], yaw: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Roll and pitch (rad) of a multirotor whose thrust produces kinematic accelerations A (ENU).

    The thrust vector is ``A + g e_up``; rotated into the heading frame it gives the tilt that a
    multirotor must hold (nose down, negative pitch, to accelerate forward). Zero thrust (free
    fall, disarmed) reads level.
    """
    f_n = A[:, 1]
    f_e = A[:, 0]
    f_up = A[:, 2] + G
    c, s = np.cos(yaw), np.sin(yaw)
    fx = c * f_n + s * f_e
    fy = -s * f_n + c * f_e
    up = np.maximum(f_up, 0.0)
    pitch = -np.arctan2(fx, up)
    roll = np.arctan2(fy, np.hypot(fx, up))
    off = (np.abs(fx) + np.abs(fy) + up) < 1e-9
    pitch[off] = 0.0
    roll[off] = 0.0
    return roll, pitch
