"""Read a .tlog into numpy columns: records, per-type tables, skip counts.

``read_tlog`` scans the file (see :mod:`gcs_ptpf.tlog.framing`), then decodes the message types
the bridge needs (``HOT_TYPES``) directly: all records of one type are gathered into a
``(n, payload_length)`` byte matrix (MAVLink 2 zero-truncated payloads padded with zeros) and
viewed through the type's packed dtype, one numpy operation per type. Any other known type is
decoded the same way on first use; ``decode_all=True`` instead decodes every other type eagerly
with pymavlink (the fallback, which also turns char arrays into ``str``). Values keep their wire
types (``float32`` positions, integer units): the numbers are exactly those a live pymavlink
connection would have produced.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.errors import LogFormatError
from gcs_ptpf.tlog import framing
from gcs_ptpf.tlog.dialect import MessageSpec, msgid_of, specs
from gcs_ptpf.tlog.table import MessageTable
from gcs_ptpf.tlog.vehicle import VehicleSamples, vehicle_samples

__all__ = ["HOT_TYPES", "MessageTable", "TelemetryLog", "parse_tlog", "read_tlog"]

#: Decoded natively and eagerly.
HOT_TYPES: tuple[str, ...] = (
    "HEARTBEAT",
    "SYS_STATUS",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "GPS_GLOBAL_ORIGIN",
    "SET_POSITION_TARGET_LOCAL_NED",
    "POSITION_TARGET_LOCAL_NED",
    "HOME_POSITION",
)
#: Ground stations use 255 by convention (QGroundControl, MAVProxy, Mission Planner).
DEFAULT_GCS_SYSIDS: tuple[int, ...] = (255,)
#: A file with no valid record in this many leading bytes is not a tlog.
PROBE_BYTES = 64 * 1024
#: HEARTBEAT ``type`` values that are not vehicles: GCS, gimbal, ADS-B, camera, ... (MAV_TYPE).
NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27, 30, 31, 32, 33, 34, 35, 36, 37, 38, 39, 41, 42})
MAV_AUTOPILOT_INVALID = 8


def decode_native(
    buf: NDArray[np.uint8], frames: framing.Frames, rows: NDArray[np.intp], spec: MessageSpec
) -> dict[str, NDArray[Any]]:
    """Decode the payloads of ``frames[rows]`` (all of type ``spec``) into columns."""
    length = spec.length
    start = frames.packet_start[rows] + frames.header[rows]
    plen = frames.payload_len[rows]
    # A zero-truncated payload at the very end of the file is gathered from a padded tail.
    at_end = start + length > len(buf)
    mat = np.zeros((len(rows), length), dtype=np.uint8)
    mat[~at_end] = framing.windows(buf, length)[start[~at_end]]
    if at_end.any():
        base = max(0, len(buf) - 2 * length)
        tail = np.concatenate((buf[base:], np.zeros(length, dtype=np.uint8)))
        mat[at_end] = framing.windows(tail, length)[start[at_end] - base]
    short = plen < length
    if short.any():  # MAVLink 2 zero-truncation, MAVLink 1 without extensions: zero the rest
        mat[short] *= np.arange(length)[None, :] < plen[short, None]
    values = mat.view(spec.dtype).reshape(len(rows))
    return {name: np.ascontiguousarray(values[name]) for name in spec.fieldnames}


def _decode_pymavlink(log: TelemetryLog, rows: NDArray[np.intp], spec: MessageSpec) -> dict:
    msgs = [log.pymavlink_message(int(i)) for i in rows]
    names = msgs[0].fieldnames if msgs else list(spec.fieldnames)
    return {n: np.asarray([getattr(m, n) for m in msgs]) for n in names}


class TelemetryLog:
    """A parsed .tlog: accepted records, decoded tables, skip statistics.

    ``frames`` holds one entry per accepted record in file order (stamp, header fields, offsets
    into ``data``); ``table(name, sysid=...)`` gives decoded columns; ``stats`` says what was
    skipped. Records whose sender is in ``gcs_sysids`` were sent by the ground station
    (``sent``); everything else was received.
    """

    def __init__(
        self,
        name: str,
        data: bytes,
        frames: framing.Frames,
        stats: framing.ScanStats,
        *,
        gcs_sysids: Iterable[int] = DEFAULT_GCS_SYSIDS,
        path: Path | None = None,
    ) -> None:
        self.name = name
        self.path = path
        self.data = data
        self.buf = np.frombuffer(data, dtype=np.uint8)
        self.frames = frames
        self.stats = stats
        self.gcs_sysids = frozenset(int(s) for s in gcs_sysids)
        self._tables: dict[int, MessageTable] = {}
        self._rows_by_id: dict[int, NDArray[np.intp]] | None = None
        self._pymavlink: Any = None

    # --- records ----------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        return (
            f"TelemetryLog({self.name!r}, records={len(self)}, systems={self.systems}, "
            f"duration_s={self.duration_s:.1f}, corrupt={self.stats.corrupt})"
        )

    @property
    def size_bytes(self) -> int:
        return len(self.data)

    @property
    def start_us(self) -> int:
        return int(self.frames.time_us.min()) if len(self) else 0

    @property
    def end_us(self) -> int:
        return int(self.frames.time_us.max()) if len(self) else 0

    @property
    def duration_s(self) -> float:
        """From the first to the last stamp of an accepted record."""
        return (self.end_us - self.start_us) / 1e6

    @property
    def sent(self) -> NDArray[np.bool_]:
        """Per record: sent by a ground station in ``gcs_sysids`` (else received)."""
        return np.isin(self.frames.sysid, list(self.gcs_sysids))

    def raw(self, index: int) -> bytes:
        """The raw MAVLink packet of record ``index`` (without its stamp)."""
        p = int(self.frames.packet_start[index])
        return self.data[p : p + int(self.frames.size[index])]

    def rows_of(self, name_or_id: str | int) -> NDArray[np.intp]:
        """Indices of the records of one message type, in file order."""
        if self._rows_by_id is None:
            ids = self.frames.msgid
            order = np.argsort(ids, kind="stable")
            uniq, first = np.unique(ids[order], return_index=True)
            bounds = [*first.tolist(), len(order)]
            self._rows_by_id = {
                int(u): order[bounds[i] : bounds[i + 1]] for i, u in enumerate(uniq.tolist())
            }
        return self._rows_by_id.get(msgid_of(name_or_id), np.zeros(0, dtype=np.intp))

    # --- counts -----------------------------------------------------------------------------

    @property
    def counts(self) -> dict[str, int]:
        """Accepted records per message type name, most frequent first."""
        ids, n = np.unique(self.frames.msgid, return_counts=True)
        table = specs()
        pairs = [(table[int(i)].name, int(c)) for i, c in zip(ids, n, strict=True)]
        return dict(sorted(pairs, key=lambda p: (-p[1], p[0])))

    def counts_by_system(self) -> dict[int, dict[str, int]]:
        """Accepted records per sender system and message type name."""
        out: dict[int, dict[str, int]] = {}
        table = specs()
        key = self.frames.sysid.astype(np.int64) << 24 | self.frames.msgid
        uniq, n = np.unique(key, return_counts=True)
        for k, c in zip(uniq.tolist(), n.tolist(), strict=True):
            out.setdefault(k >> 24, {})[table[k & 0xFFFFFF].name] = c
        return out

    @property
    def systems(self) -> list[int]:
        """Every sender system id, sorted."""
        return sorted(np.unique(self.frames.sysid).tolist())

    @property
    def components(self) -> dict[int, list[int]]:
        """Sender component ids per system."""
        key = np.unique(self.frames.sysid.astype(np.int64) << 8 | self.frames.compid)
        out: dict[int, list[int]] = {}
        for k in key.tolist():
            out.setdefault(k >> 8, []).append(k & 0xFF)
        return out

    @property
    def vehicle_ids(self) -> list[int]:
        """Systems that are vehicles: not a GCS id, and a vehicle heartbeat or a position."""
        hb = self.table("HEARTBEAT")
        is_vehicle_hb = (hb["autopilot"] != MAV_AUTOPILOT_INVALID) & ~np.isin(
            hb["type"], list(NON_VEHICLE_TYPES)
        )
        ids = set(hb.sysid[is_vehicle_hb].tolist())
        for name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
            ids |= set(self.table(name).sysid.tolist())
        return sorted(ids - self.gcs_sysids)

    # --- decoding ---------------------------------------------------------------------------

    def table(
        self, name_or_id: str | int, sysid: int | None = None, compid: int | None = None
    ) -> MessageTable:
        """Decoded messages of one type, optionally of one sender system and component.

        For SET_POSITION_TARGET_* (sent *to* a vehicle) filter on the ``target_system`` column
        instead. Unknown names raise KeyError; a known type absent from the log is empty.
        """
        msgid = msgid_of(name_or_id)
        table = self._tables.get(msgid)
        if table is None:
            table = self._decode(msgid, decoder="native")
            self._tables[msgid] = table
        if sysid is None and compid is None:
            return table
        mask = np.ones(len(table), dtype=bool)
        if sysid is not None:
            mask &= table.sysid == sysid
        if compid is not None:
            mask &= table.compid == compid
        return table.select(mask)

    def _decode(self, msgid: int, decoder: str) -> MessageTable:
        spec = specs()[msgid]
        rows = self.rows_of(msgid)
        if decoder == "pymavlink" and len(rows):
            columns = _decode_pymavlink(self, rows, spec)
        else:
            decoder = "native"
            columns = decode_native(self.buf, self.frames, rows, spec)
        return MessageTable(
            name=spec.name,
            msgid=msgid,
            record=rows.astype(np.int64),
            time_us=self.frames.time_us[rows],
            sysid=self.frames.sysid[rows],
            compid=self.frames.compid[rows],
            columns=columns,
            decoder=decoder,
        )

    def decode(self, types: Iterable[str | int], decoder: str = "native") -> None:
        """Decode the given types now (``decoder`` "native" or "pymavlink")."""
        for t in types:
            msgid = msgid_of(t)
            if msgid not in self._tables or self._tables[msgid].decoder != decoder:
                self._tables[msgid] = self._decode(msgid, decoder)

    @property
    def decoded_types(self) -> list[str]:
        return sorted(t.name for t in self._tables.values())

    def pymavlink_message(self, index: int) -> Any:
        """Record ``index`` decoded by pymavlink (the fallback for anything not tabulated)."""
        if self._pymavlink is None:
            from pymavlink.dialects.v20 import ardupilotmega

            self._pymavlink = ardupilotmega.MAVLink(None)
        msg = self._pymavlink.decode(bytearray(self.raw(index)))
        msg._timestamp = int(self.frames.time_us[index]) / 1e6
        return msg

    def messages(
        self, types: Iterable[str | int] | None = None, sysid: int | None = None
    ) -> Iterator[Any]:
        """pymavlink message objects in file order, optionally of some types and one system."""
        mask = np.ones(len(self), dtype=bool)
        if types is not None:
            mask &= np.isin(self.frames.msgid, [msgid_of(t) for t in types])
        if sysid is not None:
            mask &= self.frames.sysid == sysid
        for i in np.flatnonzero(mask).tolist():
            yield self.pymavlink_message(i)

    # --- per vehicle ------------------------------------------------------------------------

    def vehicle(self, sysid: int, **kwargs: Any) -> VehicleSamples:
        """Time-ordered samples of one vehicle (see :mod:`gcs_ptpf.tlog.vehicle`)."""
        return vehicle_samples(self, sysid, **kwargs)


def _format_hint(data: bytes) -> str:
    if data.startswith(b"ULog"):
        return " (it looks like a PX4 ULog file)"
    if data[:2] == b"\xa3\x95":
        return " (it looks like an ArduPilot DataFlash .bin log)"
    if data[:1] in (b"\xfe", b"\xfd"):
        return " (it starts with a MAVLink packet: a raw capture without tlog stamps?)"
    return ""


def parse_tlog(
    data: bytes,
    *,
    name: str = "<memory>",
    types: Iterable[str] = HOT_TYPES,
    decode_all: bool = False,
    gcs_sysids: Iterable[int] = DEFAULT_GCS_SYSIDS,
    path: Path | None = None,
) -> TelemetryLog:
    """Parse tlog bytes. Raises LogFormatError when they are empty or not a tlog."""
    data = bytes(data)
    if not data:
        raise LogFormatError(f"{name}: empty file (0 bytes), not a telemetry log")
    buf = np.frombuffer(data, dtype=np.uint8)
    probe, _ = framing.scan(buf[:PROBE_BYTES])
    if len(probe) == 0:
        raise LogFormatError(
            f"{name}: not a tlog: no valid record (8-byte big-endian microsecond stamp + "
            f"CRC-valid MAVLink 1/2 packet) in the first {min(len(data), PROBE_BYTES)} bytes"
            f"{_format_hint(data)}"
        )
    if len(probe) >= 3 and framing.contiguous_pairs(probe) == 0:
        raise LogFormatError(
            f"{name}: not a tlog: {len(probe)} MAVLink packets in the first "
            f"{min(len(data), PROBE_BYTES)} bytes but none framed as consecutive tlog records "
            "(a raw MAVLink capture without timestamps?)"
        )
    frames, stats = framing.scan(buf)
    log = TelemetryLog(name, data, frames, stats, gcs_sysids=gcs_sysids, path=path)
    log.decode(types)
    if decode_all:
        hot = {msgid_of(t) for t in types}
        rest = [int(i) for i in np.unique(frames.msgid) if int(i) not in hot]
        log.decode(rest, decoder="pymavlink")
    return log


def read_tlog(
    path: str | Path,
    *,
    types: Iterable[str] = HOT_TYPES,
    decode_all: bool = False,
    gcs_sysids: Iterable[int] = DEFAULT_GCS_SYSIDS,
) -> TelemetryLog:
    """Read a .tlog file (see the module doc). LogFormatError names the file and the reason."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except IsADirectoryError:
        raise LogFormatError(f"{p}: is a directory, not a telemetry log") from None
    except FileNotFoundError:
        raise LogFormatError(f"{p}: no such file") from None
    except OSError as exc:
        raise LogFormatError(f"{p}: cannot read: {exc.strerror or exc}") from None
    return parse_tlog(
        data, name=str(p), types=types, decode_all=decode_all, gcs_sysids=gcs_sysids, path=p
    )
