"""Telemetry logs (.tlog): read, summarise, record, play back.

- :func:`read_tlog` -> :class:`TelemetryLog`: fast vectorised reader, per-type numpy tables,
  skip counts; ``log.vehicle(sysid)`` -> :class:`VehicleSamples` on a ``time_boot_ms`` clock.
- :class:`TlogWriter`: record a two-way log in the standard format.
- :func:`summarise_to_dir`: ``summary.json`` and ``tracks.png`` for ``gcs-ptpf replay LOG``.
- :class:`Playback` (``gcs-ptpf playback``): serve a log on UDP as if live.

Heavy pieces (plotting, sockets) are imported by their modules, not here.
"""

from gcs_ptpf.tlog.framing import ScanStats, TruncatedTail
from gcs_ptpf.tlog.reader import HOT_TYPES, MessageTable, TelemetryLog, parse_tlog, read_tlog
from gcs_ptpf.tlog.vehicle import Gap, ModeChange, Series, Track, VehicleSamples
from gcs_ptpf.tlog.writer import TlogWriter

__all__ = [
    "HOT_TYPES",
    "Gap",
    "MessageTable",
    "ModeChange",
    "ScanStats",
    "Series",
    "TelemetryLog",
    "TlogWriter",
    "Track",
    "TruncatedTail",
    "VehicleSamples",
    "parse_tlog",
    "read_tlog",
]
