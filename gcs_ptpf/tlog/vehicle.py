"""Per-vehicle, time-ordered samples on a vehicle clock paced by ``time_boot_ms``.

Tlog stamps are the *arrival* time at the ground station; over a radio they come in bursts
(the real log's stamps lag the autopilot clock by 0 to 2 s). The vehicle's own ``time_boot_ms``
is smooth, so samples are placed on a *vehicle time* axis, in seconds since the log's first
stamp:

- The clock stream is every LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE and
  POSITION_TARGET_LOCAL_NED of the vehicle's autopilot component, in file order.
- **Reboot rule**: ``time_boot_ms`` dropping by more than ``reset_threshold_s`` (default 1 s)
  against the previous clock sample starts a new *segment*. Smaller backward steps are the
  jitter of different streams sampled at different instants, and stay in the segment.
- Each segment is anchored to the wall clock by the least-delayed sample: ``t = time_boot_ms /
  1000 + offset``, ``offset = min(arrival - time_boot_ms / 1000)``, since nothing arrives
  before it is sent. A segment that would start before the previous one ended is shifted
  forward, so vehicle time never runs backwards.
- Messages without ``time_boot_ms`` (HEARTBEAT, the GCS's setpoints, other components) are
  placed at ``arrival - median delay`` of the segment then running; what the GCS sent is
  stamped when it was sent, so its delay is taken as zero.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.errors import UserError
from gcs_ptpf.frames import (
    Geodetic,
    VehicleFrames,
    enu_from_geodetic,
    enu_from_ned,
    geodetic_from_enu,
)
from gcs_ptpf.mavlink.modes import is_armed, mode_name
from gcs_ptpf.tlog.table import LogTables, MessageTable

RESET_THRESHOLD_S = 1.0
CLOCK_TYPES = (
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "ATTITUDE",
    "POSITION_TARGET_LOCAL_NED",
)
#: A stream pause counts as a gap above max(MIN_GAP_S, GAP_FACTOR x its median interval).
MIN_GAP_S = 1.0
GAP_FACTOR = 5.0
#: LOCAL_POSITION_NED and GLOBAL_POSITION_INT samples are paired within this for the origin.
PAIR_WINDOW_S = 0.1


@dataclass(frozen=True)
class ClockSegment:
    """One boot of the vehicle: ``t = time_boot_ms / 1000 + offset_s``."""

    index: int
    first_record: int
    boot_ms_start: int
    boot_ms_end: int
    offset_s: float
    median_delay_s: float
    wall_start_s: float
    t_start: float
    t_end: float
    samples: int


@dataclass(frozen=True)
class VehicleClock:
    """Maps ``time_boot_ms`` and tlog stamps of one vehicle onto its vehicle time axis."""

    t0_us: int
    segments: tuple[ClockSegment, ...]
    records: NDArray[np.int64]  # the clock stream's records, sorted
    t: NDArray[np.float64]  # their vehicle times
    segment: NDArray[np.int64]  # their segments

    def at_wall(self, time_us: NDArray[np.int64], delay: bool = True) -> NDArray[np.float64]:
        """Vehicle time of messages known only by their arrival stamp."""
        w = (np.asarray(time_us, dtype=np.int64) - self.t0_us) / 1e6
        if not self.segments or not delay:
            return w
        starts = np.array([s.wall_start_s for s in self.segments])
        delays = np.array([s.median_delay_s for s in self.segments])
        seg = np.clip(np.searchsorted(starts, w, side="right") - 1, 0, len(starts) - 1)
        return w - delays[seg]

    def segment_at_wall(self, time_us: NDArray[np.int64]) -> NDArray[np.int64]:
        w = (np.asarray(time_us, dtype=np.int64) - self.t0_us) / 1e6
        if not self.segments:
            return np.zeros(len(w), dtype=np.int64)
        starts = np.array([s.wall_start_s for s in self.segments])
        return np.clip(np.searchsorted(starts, w, side="right") - 1, 0, len(starts) - 1)

    def lookup(self, records: NDArray[np.int64]) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Vehicle time and segment of records that are part of the clock stream."""
        pos = np.searchsorted(self.records, records)
        if len(records) and (
            np.any(pos >= len(self.records)) or np.any(self.records[pos] != records)
        ):
            raise ValueError("records are not part of this vehicle's clock stream")
        return self.t[pos], self.segment[pos]


def build_clock(
    t0_us: int,
    records: NDArray[np.int64],
    time_us: NDArray[np.int64],
    boot_ms: NDArray[np.int64],
    reset_threshold_s: float = RESET_THRESHOLD_S,
) -> VehicleClock:
    """The vehicle clock from its clock stream (any order; sorted by record here)."""
    order = np.argsort(records, kind="stable")
    rec, stamp, boot = records[order], time_us[order], boot_ms[order].astype(np.int64)
    n = len(rec)
    t = np.zeros(n)
    seg = np.zeros(n, dtype=np.int64)
    segments: list[ClockSegment] = []
    if n:
        resets = np.flatnonzero(np.diff(boot) < -reset_threshold_s * 1000.0) + 1
        bounds = [0, *resets.tolist(), n]
        wall = (stamp - t0_us) / 1e6
        t_prev_end = -np.inf
        for j in range(len(bounds) - 1):
            lo, hi = bounds[j], bounds[j + 1]
            b = boot[lo:hi] / 1000.0
            offset = float(np.min(wall[lo:hi] - b))
            if b.min() + offset < t_prev_end:
                offset += t_prev_end - (b.min() + offset)
            t[lo:hi] = b + offset
            seg[lo:hi] = j
            segments.append(
                ClockSegment(
                    index=j,
                    first_record=int(rec[lo]),
                    boot_ms_start=int(boot[lo]),
                    boot_ms_end=int(boot[hi - 1]),
                    offset_s=offset,
                    median_delay_s=float(np.median(wall[lo:hi] - t[lo:hi])),
                    wall_start_s=float(wall[lo]),
                    t_start=float(t[lo:hi].min()),
                    t_end=float(t[lo:hi].max()),
                    samples=hi - lo,
                )
            )
            t_prev_end = float(t[lo:hi].max())
    return VehicleClock(t0_us=t0_us, segments=tuple(segments), records=rec, t=t, segment=seg)


@dataclass(frozen=True)
class Gap:
    """A pause in one stream, on the vehicle time axis."""

    stream: str
    start_t: float
    end_t: float

    @property
    def duration_s(self) -> float:
        return self.end_t - self.start_t

    def as_dict(self) -> dict[str, float | str]:
        return {
            "stream": self.stream,
            "start_t": round(self.start_t, 3),
            "end_t": round(self.end_t, 3),
            "duration_s": round(self.duration_s, 3),
        }


@dataclass(frozen=True)
class Series:
    """One stream of one vehicle, sorted by vehicle time ``t`` (ties keep file order)."""

    name: str
    t: NDArray[np.float64]
    time_us: NDArray[np.int64]
    record: NDArray[np.int64]
    segment: NDArray[np.int64]
    columns: dict[str, NDArray[Any]] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, name: str) -> NDArray[Any]:
        return self.columns[name]

    @property
    def median_interval_s(self) -> float:
        dt = np.diff(self.t)
        dt = dt[dt > 0]
        return float(np.median(dt)) if len(dt) else float("nan")

    @property
    def rate_hz(self) -> float:
        """Median message rate while the stream runs (gaps do not lower it)."""
        m = self.median_interval_s
        return 1.0 / m if m > 0 else float("nan")

    def gap_threshold_s(self, min_gap_s: float = MIN_GAP_S, factor: float = GAP_FACTOR) -> float:
        m = self.median_interval_s
        return max(min_gap_s, factor * m) if np.isfinite(m) else min_gap_s

    def gaps(self, min_gap_s: float = MIN_GAP_S, factor: float = GAP_FACTOR) -> list[Gap]:
        """Pauses longer than ``max(min_gap_s, factor x median interval)``."""
        if len(self) < 2:
            return []
        thr = self.gap_threshold_s(min_gap_s, factor)
        dt = np.diff(self.t)
        return [
            Gap(self.name, float(self.t[k]), float(self.t[k + 1])) for k in np.flatnonzero(dt > thr)
        ]

    def vector(self, *names: str) -> NDArray[np.float64]:
        """Columns stacked into an ``(n, len(names))`` float64 array."""
        return np.stack([self.columns[n].astype(np.float64) for n in names], axis=-1)


@dataclass(frozen=True)
class ModeChange:
    """The vehicle's mode or arming state as of ``t`` (first heartbeat, then every change)."""

    t: float
    time_us: int
    mode: str
    armed: bool
    custom_mode: int
    base_mode: int

    def as_dict(self) -> dict[str, Any]:
        return {"t": round(self.t, 3), "mode": self.mode, "armed": self.armed}


@dataclass(frozen=True)
class Track:
    """Positions in one ENU frame: the mission frame at ``origin``, or local when it is None."""

    t: NDArray[np.float64]
    enu: NDArray[np.float64]
    source: NDArray[np.int8]  # 0 LOCAL_POSITION_NED, 1 GLOBAL_POSITION_INT
    origin: Geodetic | None
    vehicle_origin: Geodetic | None
    vehicle_origin_estimated: bool

    SOURCE_LOCAL = 0
    SOURCE_GLOBAL = 1

    def __len__(self) -> int:
        return len(self.t)


def _series(
    name: str,
    table: MessageTable,
    t: NDArray[np.float64],
    segment: NDArray[np.int64],
    extra: dict[str, NDArray[Any]] | None = None,
) -> Series:
    order = np.lexsort((table.record, t))
    cols = {k: v[order] for k, v in table.columns.items()}
    for k, v in (extra or {}).items():
        cols[k] = v[order]
    return Series(name, t[order], table.time_us[order], table.record[order], segment[order], cols)


def _autopilot_component(log: LogTables, sysid: int) -> int:
    """The component whose heartbeat names an autopilot; else the busiest component."""
    hb = log.table("HEARTBEAT", sysid)
    real = hb.compid[hb["autopilot"] != 8] if len(hb) else hb.compid
    pool = real if len(real) else log.frames.compid[log.frames.sysid == sysid]
    if not len(pool):
        return 1
    ids, n = np.unique(pool, return_counts=True)
    return int(ids[np.argmax(n)])


class VehicleSamples:
    """Everything one vehicle reported, and what the GCS sent it, on its vehicle time axis.

    Streams (``Series``): ``local_position`` (LOCAL_POSITION_NED, local NED metres, m/s),
    ``global_position`` (GLOBAL_POSITION_INT without lat/lon = 0 fixes, with ``lat_deg``,
    ``lon_deg``, ``alt_m``, ``relative_alt_m``, ``vn``/``ve``/``vd`` in m/s added),
    ``attitude``, ``heartbeat`` (with ``mode`` and ``armed``), ``position_target``
    (POSITION_TARGET_LOCAL_NED) and ``setpoints`` (SET_POSITION_TARGET_LOCAL_NED sent by a GCS
    with ``target_system`` = this vehicle, timed by their send stamp).
    """

    def __init__(
        self, log: LogTables, sysid: int, *, reset_threshold_s: float = RESET_THRESHOLD_S
    ) -> None:
        if sysid not in log.systems and sysid not in set(
            log.table("SET_POSITION_TARGET_LOCAL_NED")["target_system"].tolist()
        ):
            raise UserError(f"{log.name}: no system {sysid} in the log (systems: {log.systems})")
        self.log_name = log.name
        self.sysid = sysid
        self.compid = _autopilot_component(log, sysid)
        self.t0_us = log.start_us
        tables = {n: log.table(n, sysid, self.compid) for n in CLOCK_TYPES}
        recs = np.concatenate([tables[n].record for n in CLOCK_TYPES])
        stamps = np.concatenate([tables[n].time_us for n in CLOCK_TYPES])
        boot = np.concatenate([tables[n]["time_boot_ms"].astype(np.int64) for n in CLOCK_TYPES])
        self.clock = build_clock(self.t0_us, recs, stamps, boot, reset_threshold_s)

        def clocked(name: str, extra: dict | None = None, keep=None) -> Series:
            tab = tables[name] if keep is None else tables[name].select(keep)
            t, seg = self.clock.lookup(tab.record)
            return _series(name, tab, t, seg, extra)

        self.local_position = clocked("LOCAL_POSITION_NED")
        gpi = tables["GLOBAL_POSITION_INT"]
        fix = (gpi["lat"] != 0) | (gpi["lon"] != 0)
        self.zero_fixes = int(np.count_nonzero(~fix))
        g = gpi.select(fix)
        self.global_position = clocked(
            "GLOBAL_POSITION_INT",
            {
                "lat_deg": g["lat"] * 1e-7,
                "lon_deg": g["lon"] * 1e-7,
                "alt_m": g["alt"] * 1e-3,
                "relative_alt_m": g["relative_alt"] * 1e-3,
                "vn": g["vx"] * 1e-2,
                "ve": g["vy"] * 1e-2,
                "vd": g["vz"] * 1e-2,
            },
            keep=fix,
        )
        self.attitude = clocked("ATTITUDE")
        self.position_target = clocked("POSITION_TARGET_LOCAL_NED")

        hb = log.table("HEARTBEAT", sysid, self.compid)
        ht = self.clock.at_wall(hb.time_us)
        names = np.array(
            [
                mode_name(int(a), int(ty), int(b), int(c))
                for a, ty, b, c in zip(
                    hb["autopilot"], hb["type"], hb["base_mode"], hb["custom_mode"], strict=True
                )
            ],
            dtype=object,
        )
        armed = (hb["base_mode"] & 0x80) != 0
        self.heartbeat = _series(
            "HEARTBEAT",
            hb,
            ht,
            self.clock.segment_at_wall(hb.time_us),
            {"mode": names, "armed": armed},
        )
        self.autopilot = int(np.bincount(hb["autopilot"]).argmax()) if len(hb) else None
        self.mav_type = int(np.bincount(hb["type"]).argmax()) if len(hb) else None

        sp = log.table("SET_POSITION_TARGET_LOCAL_NED")
        sp = sp.select(np.isin(sp.sysid, list(log.gcs_sysids)) & (sp["target_system"] == sysid))
        self.setpoints = _series(
            "SET_POSITION_TARGET_LOCAL_NED",
            sp,
            self.clock.at_wall(sp.time_us, delay=False),
            np.full(len(sp), -1, dtype=np.int64),
        )

        self.origin = self._last_geodetic(log.table("GPS_GLOBAL_ORIGIN", sysid), "latitude")
        self.home = self._last_geodetic(log.table("HOME_POSITION", sysid), "latitude")
        self._all_records = np.flatnonzero(log.frames.sysid == sysid).astype(np.int64)
        self._all_stamps = log.frames.time_us[self._all_records]

    @staticmethod
    def _last_geodetic(table: MessageTable, lat_field: str) -> Geodetic | None:
        if not len(table):
            return None
        return Geodetic.from_mavlink(
            int(table[lat_field][-1]), int(table["longitude"][-1]), int(table["altitude"][-1])
        )

    def __repr__(self) -> str:
        return (
            f"VehicleSamples(sysid={self.sysid}, compid={self.compid}, "
            f"segments={len(self.clock.segments)}, local={len(self.local_position)}, "
            f"global={len(self.global_position)}, heartbeats={len(self.heartbeat)})"
        )

    # --- timeline ---------------------------------------------------------------------------

    @property
    def segments(self) -> tuple[ClockSegment, ...]:
        return self.clock.segments

    @property
    def reboots(self) -> int:
        return max(0, len(self.clock.segments) - 1)

    @property
    def modes(self) -> list[ModeChange]:
        """The first heartbeat and every change of mode or arming state."""
        hb = self.heartbeat
        out: list[ModeChange] = []
        last: tuple[str, bool] | None = None
        for i in range(len(hb)):
            key = (str(hb["mode"][i]), bool(hb["armed"][i]))
            if key != last:
                out.append(
                    ModeChange(
                        t=float(hb.t[i]),
                        time_us=int(hb.time_us[i]),
                        mode=key[0],
                        armed=key[1],
                        custom_mode=int(hb["custom_mode"][i]),
                        base_mode=int(hb["base_mode"][i]),
                    )
                )
                last = key
        return out

    @property
    def arm_events(self) -> list[tuple[float, bool]]:
        """(t, armed) at every change of the armed flag after the first heartbeat."""
        armed = self.heartbeat["armed"] if len(self.heartbeat) else np.zeros(0, bool)
        k = np.flatnonzero(np.diff(armed.astype(np.int8)) != 0) + 1
        return [(float(self.heartbeat.t[i]), bool(armed[i])) for i in k]

    def streams(self) -> dict[str, Series]:
        return {
            s.name: s
            for s in (
                self.local_position,
                self.global_position,
                self.attitude,
                self.position_target,
                self.heartbeat,
                self.setpoints,
            )
        }

    def gaps(
        self, min_gap_s: float = MIN_GAP_S, factor: float = GAP_FACTOR
    ) -> dict[str, list[Gap]]:
        """Gaps of every non-empty stream."""
        return {n: s.gaps(min_gap_s, factor) for n, s in self.streams().items() if len(s) > 1}

    def record_times(self) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
        """Every record this system sent with its vehicle time: the pacing for playback."""
        rec = self._all_records
        t = self.clock.at_wall(self._all_stamps)
        pos = np.searchsorted(rec, self.clock.records)
        t[pos] = self.clock.t
        return rec, t

    @property
    def start_t(self) -> float:
        _, t = self.record_times()
        return float(t.min()) if len(t) else 0.0

    @property
    def end_t(self) -> float:
        _, t = self.record_times()
        return float(t.max()) if len(t) else 0.0

    # --- positions --------------------------------------------------------------------------

    def default_origin(self) -> Geodetic | None:
        """The mission origin when none is given, in order of preference.

        GPS_GLOBAL_ORIGIN (the EKF origin), HOME_POSITION, the EKF origin estimated from
        simultaneous local and global samples (so local positions map unchanged), the first
        valid GLOBAL_POSITION_INT fix; None without any global position.
        """
        if self.origin is not None:
            return self.origin
        if self.home is not None:
            return self.home
        g = self.global_position
        if not len(g):
            return None
        first = Geodetic(float(g["lat_deg"][0]), float(g["lon_deg"][0]), float(g["alt_m"][0]))
        return self.estimate_vehicle_origin(first) or first

    def _global_enu(self, origin: Geodetic) -> NDArray[np.float64]:
        g = self.global_position
        return enu_from_geodetic(g["lat_deg"], g["lon_deg"], g["alt_m"], origin)

    def estimate_vehicle_origin(self, origin: Geodetic) -> Geodetic | None:
        """The EKF origin of LOCAL_POSITION_NED, from simultaneous local and global samples.

        The median over pairs (same boot segment, within ``PAIR_WINDOW_S``) of the global
        position minus the local one, both in the mission ENU frame; None without pairs.
        """
        lp, gp = self.local_position, self.global_position
        if not len(lp) or not len(gp):
            return None
        j = (
            np.clip(np.searchsorted(gp.t, lp.t), 1, len(gp) - 1)
            if len(gp) > 1
            else np.zeros(len(lp), int)
        )
        if len(gp) > 1:
            j = np.where(np.abs(gp.t[j - 1] - lp.t) < np.abs(gp.t[j] - lp.t), j - 1, j)
        ok = (np.abs(gp.t[j] - lp.t) <= PAIR_WINDOW_S) & (gp.segment[j] == lp.segment)
        if not ok.any():
            return None
        local_enu = enu_from_ned(lp.vector("x", "y", "z")[ok])
        delta = np.median(self._global_enu(origin)[j[ok]] - local_enu, axis=0)
        lat, lon, alt = geodetic_from_enu(delta, origin)
        return Geodetic(float(lat), float(lon), float(alt))

    def track(self, origin: Geodetic | None = None) -> Track:
        """Positions in the mission ENU frame at ``origin`` (default: ``default_origin()``).

        LOCAL_POSITION_NED is placed through the vehicle's EKF origin (GPS_GLOBAL_ORIGIN, else
        estimated); GLOBAL_POSITION_INT fills in where local position is missing (no local
        sample within half the local stream's gap threshold). Without any origin the track is
        the local frame, axes swapped to ENU.
        """
        lp, gp = self.local_position, self.global_position
        origin = origin if origin is not None else self.default_origin()
        ned = lp.vector("x", "y", "z") if len(lp) else np.zeros((0, 3))
        if origin is None:
            return Track(lp.t, enu_from_ned(ned), np.zeros(len(lp), np.int8), None, None, False)
        v_origin = self.origin
        estimated = False
        if v_origin is None:
            v_origin = self.estimate_vehicle_origin(origin)
            estimated = v_origin is not None
        if v_origin is not None:
            frames = VehicleFrames.from_origins([v_origin], origin)
            m = np.stack([frames.vector_one_to_mission(0, e) for e in np.eye(3)], axis=1)
            local_enu = ned @ m.T + frames.offsets[0]
        else:
            local_enu = enu_from_ned(ned)
        g_enu = self._global_enu(origin) if len(gp) else np.zeros((0, 3))
        if len(lp) and len(gp):
            half = 0.5 * lp.gap_threshold_s()
            k = (
                np.clip(np.searchsorted(lp.t, gp.t), 1, len(lp) - 1)
                if len(lp) > 1
                else np.zeros(len(gp), int)
            )
            near = np.minimum(np.abs(lp.t[k] - gp.t), np.abs(lp.t[np.maximum(k - 1, 0)] - gp.t))
            fill = near > half
        else:
            fill = np.ones(len(gp), dtype=bool)
        t = np.concatenate([lp.t, gp.t[fill]])
        enu = np.concatenate([local_enu, g_enu[fill]])
        src = np.concatenate([np.zeros(len(lp), np.int8), np.ones(int(fill.sum()), np.int8)])
        order = np.argsort(t, kind="stable")
        return Track(t[order], enu[order], src[order], origin, v_origin, estimated)


def vehicle_samples(log: LogTables, sysid: int, **kwargs: Any) -> VehicleSamples:
    """``VehicleSamples(log, sysid, ...)``; the function behind ``TelemetryLog.vehicle``."""
    return VehicleSamples(log, sysid, **kwargs)


__all__ = [
    "ClockSegment",
    "Gap",
    "ModeChange",
    "Series",
    "Track",
    "VehicleClock",
    "VehicleSamples",
    "build_clock",
    "is_armed",
    "vehicle_samples",
]
