"""Summarise a telemetry log: a JSON-ready dict, a terminal table, a track figure.

``summarise_to_dir(log_path, out_dir)`` is what ``gcs-ptpf replay LOG`` (without a mission)
runs: it writes ``summary.json`` and ``tracks.png`` and returns the summary.
"""

from __future__ import annotations

import itertools
import json
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from gcs_ptpf.frames import Geodetic
from gcs_ptpf.tlog.reader import TelemetryLog, read_tlog
from gcs_ptpf.tlog.vehicle import VehicleSamples

#: Stamps between these years are Unix-epoch microseconds and get printed as dates.
_EPOCH_RANGE_US = (946_684_800_000_000, 4_102_444_800_000_000)  # 2000 .. 2100


def _utc(time_us: int) -> str | None:
    if not _EPOCH_RANGE_US[0] <= time_us < _EPOCH_RANGE_US[1]:
        return None
    return datetime.fromtimestamp(time_us / 1e6, tz=UTC).isoformat(timespec="milliseconds")


def _enum_name(enum: str, value: int | None) -> str | None:
    if value is None:
        return None
    from pymavlink.dialects.v20 import ardupilotmega as mav

    entry = mav.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else str(value)


def _round(x: float, nd: int = 3) -> float | None:
    return round(float(x), nd) if np.isfinite(x) else None


def _system_summary(log: TelemetryLog, sysid: int, vehicles: set[int]) -> dict[str, Any]:
    f = log.frames
    mask = f.sysid == sysid
    stamps = f.time_us[mask]
    types: dict[str, dict[str, Any]] = {}
    for name, count in log.counts_by_system().get(sysid, {}).items():
        t = log.table(name, sysid).time_us if name in log.decoded_types else None
        if t is None:
            rows = log.rows_of(name)
            t = f.time_us[rows[f.sysid[rows] == sysid]]
        span = (t.max() - t.min()) / 1e6 if len(t) > 1 else 0.0
        types[name] = {
            "count": count,
            "mean_rate_hz": _round((count - 1) / span, 2) if span > 0 else None,
        }
    role = "gcs" if sysid in log.gcs_sysids else "vehicle" if sysid in vehicles else "other"
    return {
        "sysid": sysid,
        "role": role,
        "components": log.components.get(sysid, []),
        "records": int(mask.sum()),
        "first_s": _round((stamps.min() - log.start_us) / 1e6),
        "last_s": _round((stamps.max() - log.start_us) / 1e6),
        "types": dict(sorted(types.items(), key=lambda kv: -kv[1]["count"])),
    }


def _vehicle_summary(v: VehicleSamples) -> dict[str, Any]:
    streams = {}
    for name, s in v.streams().items():
        if not len(s):
            continue
        streams[name] = {
            "count": len(s),
            "rate_hz": _round(s.rate_hz, 2),
            "first_t": _round(s.t[0]),
            "last_t": _round(s.t[-1]),
        }
    lp = v.local_position
    bounds = None
    if len(lp):
        xyz = lp.vector("x", "y", "z")
        bounds = {"min": [_round(a) for a in xyz.min(0)], "max": [_round(a) for a in xyz.max(0)]}
    origin = v.origin or v.home
    return {
        "sysid": v.sysid,
        "compid": v.compid,
        "autopilot": _enum_name("MAV_AUTOPILOT", v.autopilot),
        "type": _enum_name("MAV_TYPE", v.mav_type),
        "start_t": _round(v.start_t),
        "end_t": _round(v.end_t),
        "duration_s": _round(v.end_t - v.start_t),
        "reboots": v.reboots,
        "boot_segments": [
            {
                "t_start": _round(s.t_start),
                "t_end": _round(s.t_end),
                "time_boot_ms": [s.boot_ms_start, s.boot_ms_end],
                "median_delay_s": _round(s.median_delay_s),
            }
            for s in v.segments
        ],
        "modes": [m.as_dict() for m in v.modes],
        "arm_events": [{"t": _round(t), "armed": a} for t, a in v.arm_events],
        "streams": streams,
        "gaps": {k: [g.as_dict() for g in gs] for k, gs in v.gaps().items() if gs},
        "zero_fixes_skipped": v.zero_fixes,
        "local_position_bounds_ned_m": bounds,
        "origin": None
        if origin is None
        else {"lat": origin.lat, "lon": origin.lon, "alt": origin.alt},
        "setpoints_received_from_gcs": len(v.setpoints),
    }


def summarise(log: TelemetryLog) -> dict[str, Any]:
    """Systems, duration, per-type counts and rates, modes, arming, gaps, corruption."""
    vehicle_ids = log.vehicle_ids
    return {
        "file": log.name,
        "bytes": log.size_bytes,
        "records": len(log),
        "start_utc": _utc(log.start_us),
        "end_utc": _utc(log.end_us),
        "duration_s": _round(log.duration_s),
        "skipped": log.stats.as_dict(),
        "message_counts": log.counts,
        "systems": [_system_summary(log, s, set(vehicle_ids)) for s in log.systems],
        "vehicles": [_vehicle_summary(log.vehicle(s)) for s in vehicle_ids],
        "time_axis": "t: seconds since the first record, paced by each vehicle's time_boot_ms",
    }


def render_summary(summary: dict[str, Any]) -> Any:
    """A rich renderable (tables) of a summary."""
    from rich.console import Group
    from rich.table import Table

    head = Table(title=f"{summary['file']}", show_header=False, box=None)
    sk = summary["skipped"]
    tail = sk["truncated_tail"]
    for k, v in (
        ("records", f"{summary['records']:,} ({summary['bytes']:,} bytes)"),
        ("start (UTC)", summary["start_utc"] or "-"),
        ("duration", f"{summary['duration_s']:.1f} s"),
        (
            "corrupt",
            f"{sk['corrupt']} ({sk['crc_errors']} CRC errors, {sk['garbage_regions']} "
            f"garbage runs / {sk['garbage_bytes']} bytes)",
        ),
        ("unknown ids", str(sk["unknown"])),
        (
            "truncated tail",
            "-"
            if tail is None
            else f"{tail['available']} of {tail['needed'] or '?'} bytes at {tail['offset']}",
        ),
    ):
        head.add_row(k, v)
    systems = Table(title="systems")
    for col in ("sysid", "role", "components", "records", "first s", "last s", "busiest types"):
        systems.add_column(col)
    for s in summary["systems"]:
        busiest = ", ".join(f"{n} {d['count']}" for n, d in list(s["types"].items())[:3])
        systems.add_row(
            str(s["sysid"]),
            s["role"],
            ",".join(map(str, s["components"])),
            f"{s['records']:,}",
            f"{s['first_s']:.1f}",
            f"{s['last_s']:.1f}",
            busiest,
        )
    parts: list[Any] = [head, systems]
    for v in summary["vehicles"]:
        t = Table(
            title=f"vehicle {v['sysid']} ({v['autopilot']}, {v['type']}), "
            f"{v['duration_s']:.1f} s, {v['reboots']} reboot(s)"
        )
        for col in ("stream", "count", "rate Hz", "first t", "last t", "gaps > threshold"):
            t.add_column(col)
        for name, s in v["streams"].items():
            gaps = v["gaps"].get(name, [])
            longest = max((g["duration_s"] for g in gaps), default=None)
            gtxt = f"{len(gaps)} (longest {longest:.1f} s)" if gaps else "-"
            t.add_row(
                name,
                f"{s['count']:,}",
                f"{s['rate_hz']}",
                f"{s['first_t']:.1f}",
                f"{s['last_t']:.1f}",
                gtxt,
            )
        modes = Table(title=f"vehicle {v['sysid']} modes")
        for col in ("t", "mode", "armed"):
            modes.add_column(col)
        for m in v["modes"]:
            modes.add_row(f"{m['t']:.1f}", m["mode"], "yes" if m["armed"] else "no")
        parts += [t, modes]
    return Group(*parts)


def print_summary(summary: dict[str, Any], console: Any = None) -> None:
    from rich.console import Console

    (console or Console()).print(render_summary(summary))


def plot_tracks(log: TelemetryLog, path: str | Path, *, origin: Geodetic | None = None) -> Path:
    """Top view (mission ENU) and height over time of every vehicle, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(path)
    fig, (top, alt) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.4]})
    vehicles = [log.vehicle(s) for s in log.vehicle_ids]
    if origin is None:
        origin = next((o for v in vehicles if (o := v.default_origin()) is not None), None)
    for i, v in enumerate(vehicles):
        color = f"C{i % 10}"
        tr = v.track(origin)
        loc = tr.source == tr.SOURCE_LOCAL
        top.plot(
            tr.enu[loc, 0],
            tr.enu[loc, 1],
            ".",
            ms=2,
            color=color,
            label=f"sys {v.sysid} LOCAL_POSITION_NED",
        )
        if (~loc).any():
            top.plot(
                tr.enu[~loc, 0],
                tr.enu[~loc, 1],
                "x",
                ms=3,
                alpha=0.5,
                color=color,
                label=f"sys {v.sysid} GLOBAL_POSITION_INT (no local)",
            )
        lp, gp = v.local_position, v.global_position
        if len(gp):
            alt.plot(
                gp.t,
                gp["relative_alt_m"],
                "-",
                lw=0.7,
                alpha=0.6,
                color=color,
                label=f"sys {v.sysid} relative_alt (GLOBAL_POSITION_INT)",
            )
        if len(lp):
            alt.plot(lp.t, -lp["z"], ".", ms=2, color=color, label=f"sys {v.sysid} -z (LOCAL)")
        for t0, t1 in _armed_spans(v):
            alt.axvspan(t0, t1, color=color, alpha=0.08, lw=0)
    frame = "local frame" if origin is None else f"ENU at {origin.lat:.6f}, {origin.lon:.6f}"
    top.set(title=f"top view ({frame})", xlabel="east (m)", ylabel="north (m)")
    top.set_aspect("equal", adjustable="datalim")
    alt.set(title="height (shaded: armed)", xlabel="vehicle time since log start (s)", ylabel="m")
    for ax in (top, alt):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(Path(log.name).name)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _armed_spans(v: VehicleSamples) -> list[tuple[float, float]]:
    hb = v.heartbeat
    if not len(hb):
        return []
    armed = hb["armed"].astype(bool)
    edges = np.flatnonzero(np.diff(armed.astype(np.int8))) + 1
    bounds = [0, *edges.tolist(), len(armed)]
    return [(float(hb.t[a]), float(hb.t[b - 1])) for a, b in itertools.pairwise(bounds) if armed[a]]


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        return x.item()
    return x


def summarise_to_dir(
    log_path: str | Path, out_dir: str | Path, *, origin: Geodetic | None = None
) -> dict[str, Any]:
    """Read a log; write ``summary.json`` and ``tracks.png`` into ``out_dir``, return it."""
    log = read_tlog(log_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = _jsonable(summarise(log))
    plot_tracks(log, out / "tracks.png", origin=origin)
    summary["outputs"] = {"summary": str(out / "summary.json"), "tracks": str(out / "tracks.png")}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
