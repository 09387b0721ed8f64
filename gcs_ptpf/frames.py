"""Frames and units: the one module that converts between the mission frame and MAVLink's.

The control law works in one East-North-Up (ENU) *mission frame* anchored at a geodetic origin
given by the mission file. Every vehicle reports LOCAL_POSITION_NED in its *own* local
North-East-Down frame, whose origin is that vehicle's EKF origin (GPS_GLOBAL_ORIGIN), or, for a
vehicle without GPS, a configured offset. This module owns every conversion between them:

- ENU <-> NED axis swap (``N = y_enu, E = x_enu, D = -z_enu``) for positions, velocities and
  accelerations alike;
- WGS-84 geodetic <-> ECEF <-> local tangent plane (exact, no flat-earth approximation), so two
  vehicles whose origins are far apart are still placed correctly;
- MAVLink integer units (1e-7 degrees, millimetres, centimetres per second).

Acceleration setpoints are kinematic: autopilots compensate gravity, so hover is ``afz = 0`` and
"up by a" is ``afz = -a``. That is just the ENU->NED swap; no gravity term is added here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# WGS-84 ellipsoid.
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)
WGS84_B = WGS84_A * (1.0 - WGS84_F)
WGS84_EP2 = (WGS84_A**2 - WGS84_B**2) / WGS84_B**2

#: The axis swap is its own inverse: ENU -> NED and NED -> ENU are the same matrix.
_SWAP = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def ned_from_enu(v: ArrayLike) -> NDArray[np.float64]:
    """Convert ENU vectors (..., 3) to NED: ``[N, E, D] = [y, x, -z]``."""
    a = np.asarray(v, dtype=float)
    return np.stack([a[..., 1], a[..., 0], -a[..., 2]], axis=-1)


def enu_from_ned(v: ArrayLike) -> NDArray[np.float64]:
    """Convert NED vectors (..., 3) to ENU: ``[E, N, U] = [y, x, -z]``."""
    return ned_from_enu(v)  # the swap is an involution


@dataclass(frozen=True)
class Geodetic:
    """A WGS-84 geodetic point: latitude and longitude in degrees, altitude (AMSL) in metres."""

    lat: float
    lon: float
    alt: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat) and -90.0 <= self.lat <= 90.0):
            raise ValueError(f"latitude must be in [-90, 90] degrees, got {self.lat!r}")
        if not (np.isfinite(self.lon) and -180.0 <= self.lon <= 180.0):
            raise ValueError(f"longitude must be in [-180, 180] degrees, got {self.lon!r}")
        if not np.isfinite(self.alt):
            raise ValueError(f"altitude must be finite, got {self.alt!r}")

    @classmethod
    def from_mavlink(cls, lat_e7: int, lon_e7: int, alt_mm: int) -> Geodetic:
        """From MAVLink integer units (degE7, degE7, mm), as in GPS_GLOBAL_ORIGIN."""
        return cls(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_mm * 1e-3)

    def to_mavlink(self) -> tuple[int, int, int]:
        """To MAVLink integer units (degE7, degE7, mm)."""
        return (
            round(self.lat * 1e7),
            round(self.lon * 1e7),
            round(self.alt * 1e3),
        )


def ecef_from_geodetic(lat: ArrayLike, lon: ArrayLike, alt: ArrayLike) -> NDArray[np.float64]:
    """WGS-84 geodetic (degrees, metres) to Earth-centred Earth-fixed coordinates (..., 3)."""
    phi = np.radians(np.asarray(lat, dtype=float))
    lam = np.radians(np.asarray(lon, dtype=float))
    h = np.asarray(alt, dtype=float)
    sphi, cphi = np.sin(phi), np.cos(phi)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sphi**2)
    return np.stack(
        [
            (n + h) * cphi * np.cos(lam),
            (n + h) * cphi * np.sin(lam),
            (n * (1.0 - WGS84_E2) + h) * sphi,
        ],
        axis=-1,
    )


def geodetic_from_ecef(xyz: ArrayLike) -> tuple[NDArray, NDArray, NDArray]:
    """ECEF (..., 3) to WGS-84 (lat, lon in degrees; alt in metres).

    Bowring's closed form followed by two Newton refinements: sub-millimetre near the Earth's
    surface, which is far below anything a GNSS fix resolves.
    """
    p = np.asarray(xyz, dtype=float)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    lon = np.arctan2(y, x)
    r = np.hypot(x, y)
    theta = np.arctan2(z * WGS84_A, r * WGS84_B)
    lat = np.arctan2(
        z + WGS84_EP2 * WGS84_B * np.sin(theta) ** 3,
        r - WGS84_E2 * WGS84_A * np.cos(theta) ** 3,
    )
    for _ in range(2):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        alt = r / np.cos(lat) - n
        lat = np.arctan2(z, r * (1.0 - WGS84_E2 * n / (n + alt)))
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    alt = r / np.cos(lat) - n
    return np.degrees(lat), np.degrees(lon), alt


def enu_rotation(origin: Geodetic) -> NDArray[np.float64]:
    """Rotation matrix taking ECEF difference vectors into the ENU tangent plane at ``origin``."""
    phi, lam = np.radians(origin.lat), np.radians(origin.lon)
    sphi, cphi, slam, clam = np.sin(phi), np.cos(phi), np.sin(lam), np.cos(lam)
    return np.array(
        [
            [-slam, clam, 0.0],
            [-sphi * clam, -sphi * slam, cphi],
            [cphi * clam, cphi * slam, sphi],
        ]
    )


def enu_from_geodetic(
    lat: ArrayLike, lon: ArrayLike, alt: ArrayLike, origin: Geodetic
) -> NDArray[np.float64]:
    """Geodetic points to ENU coordinates (..., 3) in the tangent plane at ``origin``."""
    d = ecef_from_geodetic(lat, lon, alt) - ecef_from_geodetic(origin.lat, origin.lon, origin.alt)
    return d @ enu_rotation(origin).T


def geodetic_from_enu(enu: ArrayLike, origin: Geodetic) -> tuple[NDArray, NDArray, NDArray]:
    """ENU coordinates (..., 3) in the tangent plane at ``origin`` to geodetic (lat, lon, alt)."""
    e = np.asarray(enu, dtype=float)
    ecef = e @ enu_rotation(origin) + ecef_from_geodetic(origin.lat, origin.lon, origin.alt)
    return geodetic_from_ecef(ecef)


class VehicleFrames:
    """Per-vehicle local NED frames placed in the common ENU mission frame, vectorised.

    Vehicle ``i``'s local NED vector ``x`` maps into the mission frame as
    ``R[i] @ swap(x) + offset[i]`` where ``R[i]`` rotates the ENU tangent plane at the vehicle's
    origin into the mission's (a few micro-radians over a field, kept for exactness) and
    ``offset[i]`` is the vehicle origin's mission-frame position. Velocities and accelerations
    use the rotation only.
    """

    def __init__(self, rotations: NDArray[np.float64], offsets: NDArray[np.float64]) -> None:
        rotations = np.asarray(rotations, dtype=float)
        offsets = np.asarray(offsets, dtype=float)
        if rotations.ndim != 3 or rotations.shape[1:] != (3, 3):
            raise ValueError(f"rotations must be (N, 3, 3), got {rotations.shape}")
        if offsets.shape != (rotations.shape[0], 3):
            raise ValueError(f"offsets must be ({rotations.shape[0]}, 3), got {offsets.shape}")
        self.rotations = rotations
        # Fold the ENU<->NED swap into the rotation once: NED local -> ENU mission.
        self._to_mission = rotations @ _SWAP
        self._to_local = np.transpose(self._to_mission, (0, 2, 1))
        self.offsets = offsets

    @property
    def count(self) -> int:
        return self.offsets.shape[0]

    @classmethod
    def from_origins(cls, origins: list[Geodetic], mission_origin: Geodetic) -> VehicleFrames:
        """Frames for vehicles whose local origins are known geodetic points."""
        r_m = enu_rotation(mission_origin)
        rots = []
        offs = []
        for o in origins:
            # ENU at the vehicle origin -> ECEF -> ENU at the mission origin.
            rots.append(r_m @ enu_rotation(o).T)
            offs.append(enu_from_geodetic(o.lat, o.lon, o.alt, mission_origin))
        return cls(np.array(rots).reshape(-1, 3, 3), np.array(offs).reshape(-1, 3))

    @classmethod
    def from_offsets(cls, offsets_enu: ArrayLike) -> VehicleFrames:
        """Frames for vehicles without GPS: local origins at given mission-frame points, axes aligned."""
        offs = np.asarray(offsets_enu, dtype=float).reshape(-1, 3)
        return cls(np.broadcast_to(np.eye(3), (offs.shape[0], 3, 3)).copy(), offs)

    def rows_to_mission(self, rows: NDArray[np.int64], ned_p: NDArray[np.float64],
                        ned_v: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Positions and velocities (k, 3) of the vehicles ``rows`` from local NED to mission ENU."""
        R = self._to_mission[rows]
        return (np.einsum("nij,nj->ni", R, ned_p) + self.offsets[rows],
                np.einsum("nij,nj->ni", R, ned_v))

    def rows_vector_to_local(self, rows: NDArray[np.int64], enu: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mission-frame vectors (k, 3) of the vehicles ``rows`` to their local NED."""
        return np.einsum("nij,nj->ni", self._to_local[rows], enu)

    def rows_position_to_local(self, rows: NDArray[np.int64],
                               enu: NDArray[np.float64]) -> NDArray[np.float64]:
        """Mission-frame positions (k, 3) of the vehicles ``rows`` to their local NED."""
        return np.einsum("nij,nj->ni", self._to_local[rows], enu - self.offsets[rows])

    def subset_rows(self, rows: NDArray[np.int64]) -> VehicleFrames:
        """The frames of the vehicles ``rows``, as a set of ``len(rows)``."""
        return VehicleFrames(self.rotations[rows], self.offsets[rows])

    def subset(self, index: int) -> VehicleFrames:
        """The frame of one vehicle as a one-vehicle set."""
        return VehicleFrames(
            self.rotations[index : index + 1], self.offsets[index : index + 1]
        )

    def position_to_mission(self, ned: ArrayLike) -> NDArray[np.float64]:
        """Local NED positions (N, 3) to mission ENU positions (N, 3)."""
        x = np.asarray(ned, dtype=float)
        return np.einsum("nij,nj->ni", self._to_mission, x) + self.offsets

    def vector_to_mission(self, ned: ArrayLike) -> NDArray[np.float64]:
        """Local NED velocities or accelerations (N, 3) to the mission ENU frame (N, 3)."""
        return np.einsum("nij,nj->ni", self._to_mission, np.asarray(ned, dtype=float))

    def position_to_local(self, enu: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU positions (N, 3) to each vehicle's local NED (N, 3)."""
        x = np.asarray(enu, dtype=float) - self.offsets
        return np.einsum("nij,nj->ni", self._to_local, x)

    def vector_to_local(self, enu: ArrayLike) -> NDArray[np.float64]:
        """Mission ENU velocities or accelerations (N, 3) to each vehicle's local NED (N, 3)."""
        return np.einsum("nij,nj->ni", self._to_local, np.asarray(enu, dtype=float))

    def position_one_to_mission(self, index: int, ned: ArrayLike) -> NDArray[np.float64]:
        """One vehicle's local NED position (3,) to the mission frame (3,)."""
        return self._to_mission[index] @ np.asarray(ned, dtype=float) + self.offsets[index]

    def vector_one_to_mission(self, index: int, ned: ArrayLike) -> NDArray[np.float64]:
        """One vehicle's local NED vector (3,) to the mission frame (3,)."""
        return self._to_mission[index] @ np.asarray(ned, dtype=float)

    def vector_one_to_local(self, index: int, enu: ArrayLike) -> NDArray[np.float64]:
        """A mission-frame vector (3,) to vehicle ``index``'s local NED (3,)."""
        return self._to_local[index] @ np.asarray(enu, dtype=float)


# --- MAVLink integer units --------------------------------------------------------------------


def degE7(deg: float) -> int:
    """Degrees to MAVLink's 1e-7 degree integers, rounded."""
    return round(deg * 1e7)


def mm(metres: float) -> int:
    """Metres to MAVLink's millimetre integers, rounded."""
    return round(metres * 1e3)


def cm_s(metres_per_second: float) -> int:
    """m/s to MAVLink's cm/s integers, rounded."""
    return round(metres_per_second * 1e2)
