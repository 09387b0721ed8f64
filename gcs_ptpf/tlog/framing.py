"""Find the records of a .tlog in a byte buffer: vectorised candidate scan, CRC, resync.

A record is an 8-byte big-endian microsecond stamp followed by one raw MAVLink packet. The file
has no record lengths of its own, so one corrupted length byte would derail a sequential walk.
Instead every ``0xFE``/``0xFD`` byte is a candidate packet start; a candidate is *valid* when
its header is consistent (known message id, length within the message's payload size, only the
signing incompatibility flag) and its CRC-16/MCRF4XX with the message's CRC_EXTRA matches. Valid
candidates are accepted greedily from the start of the file, skipping any that overlap an
accepted record, so resynchronisation after garbage is simply "the next valid, non-overlapping
record". The bytes between accepted records are then classified by a structural walk: framed
records of a known type (CRC failures), framed records of an unknown type, garbage, and a
truncated last record.

A CRC-valid candidate inside garbage has a 1 in 65,536 chance of being noise; a record that is
framed next to no other accepted record ("orphan") must also have a stamp within
``ORPHAN_STAMP_WINDOW_US`` of an accepted neighbour, which removes those. Stamps are not covered
by the CRC: an isolated stamp that disagrees with both neighbours (which agree with each other)
by more than ``SPIKE_US`` is repaired to its predecessor's value and counted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from gcs_ptpf.crc import crc16_columns
from gcs_ptpf.mavlink.header import HEADER_V1, HEADER_V2, IFLAG_SIGNED, MAGIC_V1, MAGIC_V2, SIGNATURE_BYTES
from gcs_ptpf.tlog.dialect import LookupTables, lookup_tables

STAMP_BYTES = 8
#: Spike rule for stamps (not covered by the CRC): jump away from and back to the neighbours.
SPIKE_US = 60_000_000
#: An orphan record must be stamped within this of an accepted neighbour to be believed.
ORPHAN_STAMP_WINDOW_US = 600_000_000
#: Rows of the byte matrix handed to the CRC at once (bounds memory on large files).
_CRC_CHUNK = 1 << 18


@dataclass(frozen=True)
class Frames:
    """The accepted records, in file order (all arrays have one entry per record)."""

    start: NDArray[np.int64]  # offset of the record (its stamp)
    size: NDArray[np.int64]  # packet bytes (header, payload, CRC, signature)
    header: NDArray[np.int64]  # 6 (MAVLink 1) or 10 (MAVLink 2)
    payload_len: NDArray[np.int64]
    msgid: NDArray[np.int64]
    sysid: NDArray[np.uint8]
    compid: NDArray[np.uint8]
    seq: NDArray[np.uint8]
    signed: NDArray[np.bool_]
    time_us: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.start)

    @property
    def packet_start(self) -> NDArray[np.int64]:
        return self.start + STAMP_BYTES

    @property
    def end(self) -> NDArray[np.int64]:
        return self.start + STAMP_BYTES + self.size

    @property
    def version(self) -> NDArray[np.uint8]:
        return np.where(self.header == HEADER_V2, 2, 1).astype(np.uint8)


@dataclass(frozen=True)
class TruncatedTail:
    """A last record cut short: where it starts, the bytes present, the bytes it declares."""

    offset: int
    available: int
    needed: int | None  # None when even the packet header is missing

    def as_dict(self) -> dict[str, int | None]:
        return {"offset": self.offset, "available": self.available, "needed": self.needed}


@dataclass
class ScanStats:
    """What was skipped, and why."""

    crc_errors: int = 0  # framed records of a known type failing the CRC (or impossible length)
    unknown: int = 0  # framed records whose message id the dialect does not know
    garbage_regions: int = 0  # runs of bytes that frame as no record at all
    garbage_bytes: int = 0
    repaired_stamps: int = 0
    truncated_tail: TruncatedTail | None = None
    unknown_ids: dict[int, int] = field(default_factory=dict)

    @property
    def corrupt(self) -> int:
        """Corrupted records skipped: CRC failures plus garbage runs (one per run)."""
        return self.crc_errors + self.garbage_regions

    def as_dict(self) -> dict:
        return {
            "corrupt": self.corrupt,
            "crc_errors": self.crc_errors,
            "unknown": self.unknown,
            "unknown_ids": {str(k): v for k, v in sorted(self.unknown_ids.items())},
            "garbage_regions": self.garbage_regions,
            "garbage_bytes": self.garbage_bytes,
            "repaired_stamps": self.repaired_stamps,
            "truncated_tail": None
            if self.truncated_tail is None
            else self.truncated_tail.as_dict(),
        }


@dataclass(frozen=True)
class _Candidates:
    pos: NDArray[np.int64]  # packet offset (the magic byte)
    header: NDArray[np.int64]
    payload_len: NDArray[np.int64]
    msgid: NDArray[np.int64]
    size: NDArray[np.int64]
    signed: NDArray[np.bool_]
    table_pos: NDArray[np.intp]


def _gather(buf: NDArray[np.uint8], idx: NDArray[np.int64]) -> NDArray[np.int64]:
    """``buf[idx]`` as int64, with out-of-range indices reading 0 (callers mask them)."""
    n = len(buf)
    safe = np.minimum(idx, n - 1)
    return np.where(idx < n, buf[safe], 0).astype(np.int64)


def _candidates(buf: NDArray[np.uint8], tables: LookupTables) -> _Candidates:
    """Every magic byte whose header is self-consistent and whose packet fits in the buffer."""
    n = len(buf)
    pos = np.flatnonzero((buf == MAGIC_V1) | (buf == MAGIC_V2)).astype(np.int64)
    pos = pos[pos >= STAMP_BYTES]
    v2 = buf[pos] == MAGIC_V2
    header = np.where(v2, HEADER_V2, HEADER_V1).astype(np.int64)
    keep = pos + header <= n
    pos, v2, header = pos[keep], v2[keep], header[keep]

    plen = _gather(buf, pos + 1)
    incompat = np.where(v2, _gather(buf, pos + 2), 0)
    msgid = np.where(
        v2,
        _gather(buf, pos + 7) | (_gather(buf, pos + 8) << 8) | (_gather(buf, pos + 9) << 16),
        _gather(buf, pos + 5),
    )
    signed = (incompat & IFLAG_SIGNED) != 0
    size = header + plen + 2 + np.where(signed, SIGNATURE_BYTES, 0)
    known, tpos = tables.find(msgid)
    ok = (
        known
        & ((incompat & ~IFLAG_SIGNED) == 0)
        & (plen <= tables.length[tpos])
        & (pos + size <= n)
    )
    return _Candidates(
        pos=pos[ok],
        header=header[ok],
        payload_len=plen[ok],
        msgid=msgid[ok],
        size=size[ok],
        signed=signed[ok],
        table_pos=tpos[ok],
    )


def _crc_ok(buf: NDArray[np.uint8], c: _Candidates, tables: LookupTables) -> NDArray[np.bool_]:
    """Check every candidate's CRC, grouped by checksummed length so each group is one matrix."""
    covered = c.header - 1 + c.payload_len  # header after the magic, then the payload
    crc_at = c.pos + c.header + c.payload_len
    received = _gather(buf, crc_at) | (_gather(buf, crc_at + 1) << 8)
    ok = np.zeros(len(c.pos), dtype=bool)
    order = np.argsort(covered, kind="stable")
    lengths, first = np.unique(covered[order], return_index=True)
    bounds = [*first.tolist(), len(order)]
    for g, length in enumerate(lengths.tolist()):
        rows = order[bounds[g] : bounds[g + 1]]
        window = windows(buf, length)
        for lo in range(0, len(rows), _CRC_CHUNK):
            r = rows[lo : lo + _CRC_CHUNK]
            cols = np.ascontiguousarray(window[c.pos[r] + 1].T)
            crc = crc16_columns(cols, tables.crc_extra[c.table_pos[r]])
            ok[r] = crc == received[r]
    return ok


def windows(buf: NDArray[np.uint8], length: int) -> NDArray[np.uint8]:
    """A read-only ``(len(buf) - length + 1, length)`` view: row ``i`` is ``buf[i:i+length]``.

    Gathering rows of this view copies ``length`` bytes per index, where fancy indexing with an
    ``(n, length)`` index matrix would first build eight times that in indices.
    """
    if length > len(buf):
        return np.zeros((0, length), dtype=np.uint8)
    return np.lib.stride_tricks.sliding_window_view(buf, length)


def _resolve_overlaps(start: NDArray[np.int64], end: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Greedy in file order: accept a record unless it overlaps an already accepted one.

    Only records starting before the running maximum end of *all* earlier candidates can
    conflict; those few are decided in a Python loop, the rest are accepted as a block.
    """
    accept = np.ones(len(start), dtype=bool)
    if len(start) < 2:
        return accept
    prev_max_end = np.concatenate(([-1], np.maximum.accumulate(end)[:-1]))
    suspect = start < prev_max_end
    if not suspect.any():
        return accept
    # Max end over the never-conflicting (hence accepted) records before each index.
    clean_end = np.where(suspect, -1, end)
    clean_prefix = np.concatenate(([-1], np.maximum.accumulate(clean_end)[:-1]))
    accepted_suspect_end = -1
    for k in np.flatnonzero(suspect).tolist():
        if start[k] >= max(int(clean_prefix[k]), accepted_suspect_end):
            accepted_suspect_end = max(accepted_suspect_end, int(end[k]))
        else:
            accept[k] = False
    return accept


def _stamps(buf: NDArray[np.uint8], start: NDArray[np.int64]) -> NDArray[np.int64]:
    raw = np.ascontiguousarray(windows(buf, STAMP_BYTES)[start]).view(">u8").ravel()
    return np.minimum(raw, np.iinfo(np.int64).max).astype(np.int64)


def _plausible_orphans(
    start: NDArray[np.int64], end: NDArray[np.int64], stamp: NDArray[np.int64]
) -> NDArray[np.bool_]:
    """False for records framed next to no accepted record whose stamp fits neither neighbour."""
    n = len(start)
    keep = np.ones(n, dtype=bool)
    if n < 2:
        return keep
    contig = start[1:] == end[:-1]
    orphan = ~np.concatenate(([False], contig)) & ~np.concatenate((contig, [False]))
    if not orphan.any():
        return keep
    # Differences computed in float: corrupted stamps can be near 2**63.
    s = stamp.astype(np.float64)
    gap_prev = np.abs(np.diff(s, prepend=np.nan))
    gap_next = np.abs(np.diff(s, append=np.nan))
    near = (gap_prev <= ORPHAN_STAMP_WINDOW_US) | (gap_next <= ORPHAN_STAMP_WINDOW_US)
    keep[orphan & ~near] = False
    return keep


def repair_stamp_spikes(stamp: NDArray[np.int64]) -> tuple[NDArray[np.int64], int]:
    """Replace isolated stamp spikes (see module doc) by the previous stamp; return the count."""
    t = stamp.astype(np.float64)
    n = len(t)
    if n < 3:
        return stamp, 0
    spike = np.zeros(n, dtype=bool)
    d_prev = np.abs(t[1:-1] - t[:-2])
    d_next = np.abs(t[2:] - t[1:-1])
    d_span = np.abs(t[2:] - t[:-2])
    spike[1:-1] = (d_prev > SPIKE_US) & (d_next > SPIKE_US) & (d_span <= SPIKE_US)
    # Ends: a first/last stamp far from two neighbours that agree.
    spike[0] = abs(t[0] - t[1]) > SPIKE_US and abs(t[1] - t[2]) <= SPIKE_US
    spike[-1] = abs(t[-1] - t[-2]) > SPIKE_US and abs(t[-2] - t[-3]) <= SPIKE_US
    if not spike.any():
        return stamp, 0
    out = stamp.copy()
    idx = np.flatnonzero(spike)
    out[idx[idx > 0]] = stamp[idx[idx > 0] - 1]
    if spike[0]:
        out[0] = stamp[1]
    return out, int(spike.sum())


def _framed_size(buf: NDArray[np.uint8], p: int) -> tuple[int | None, int | None]:
    """Structural record at ``p``: (record bytes or None if unframed, msgid or None)."""
    n = len(buf)
    m = p + STAMP_BYTES
    if m >= n or buf[m] not in (MAGIC_V1, MAGIC_V2):
        return None, None
    header = HEADER_V2 if buf[m] == MAGIC_V2 else HEADER_V1
    if m + header > n:
        return None, None
    plen = int(buf[m + 1])
    if header == HEADER_V2:
        sig = SIGNATURE_BYTES if buf[m + 2] & IFLAG_SIGNED else 0
        msgid = int(buf[m + 7]) | int(buf[m + 8]) << 8 | int(buf[m + 9]) << 16
    else:
        sig = 0
        msgid = int(buf[m + 5])
    return STAMP_BYTES + header + plen + 2 + sig, msgid


def _classify_gap(
    buf: NDArray[np.uint8], a: int, b: int, stats: ScanStats, tables: LookupTables, tail: bool
) -> None:
    """Account for the skipped bytes ``[a, b)`` between accepted records."""
    n = len(buf)
    p = a
    while p < b:
        size, msgid = _framed_size(buf, p)
        if tail and (size is None or p + size > n) and _looks_like_record_start(buf, p):
            stats.truncated_tail = TruncatedTail(offset=p, available=n - p, needed=size)
            return
        if size is None or p + size > b:
            stats.garbage_regions += 1
            stats.garbage_bytes += b - p
            return
        assert msgid is not None
        known, _ = tables.find(np.array([msgid], dtype=np.int64))
        if known[0]:
            stats.crc_errors += 1
        else:
            stats.unknown += 1
            stats.unknown_ids[msgid] = stats.unknown_ids.get(msgid, 0) + 1
        p += size


def _looks_like_record_start(buf: NDArray[np.uint8], p: int) -> bool:
    """A stamp, then a magic byte or the end of the file."""
    m = p + STAMP_BYTES
    return m >= len(buf) or buf[m] in (MAGIC_V1, MAGIC_V2)


def scan(buf: NDArray[np.uint8]) -> tuple[Frames, ScanStats]:
    """Find, validate and account for every record in ``buf`` (see the module doc)."""
    tables = lookup_tables()
    stats = ScanStats()
    c = _candidates(buf, tables)
    valid = _crc_ok(buf, c, tables)
    idx = np.flatnonzero(valid)
    start = c.pos[idx] - STAMP_BYTES
    end = c.pos[idx] + c.size[idx]
    keep = _resolve_overlaps(start, end)
    idx, start, end = idx[keep], start[keep], end[keep]
    stamp = _stamps(buf, start)
    keep = _plausible_orphans(start, end, stamp)
    idx, start, end, stamp = idx[keep], start[keep], end[keep], stamp[keep]
    stamp, stats.repaired_stamps = repair_stamp_spikes(stamp)

    # Account for every skipped byte range, head and tail included.
    prev_end = np.concatenate(([0], end[:-1])) if len(end) else np.zeros(0, np.int64)
    for k in np.flatnonzero(start > prev_end).tolist():
        _classify_gap(buf, int(prev_end[k]), int(start[k]), stats, tables, tail=False)
    last = int(end[-1]) if len(end) else 0
    if last < len(buf):
        _classify_gap(buf, last, len(buf), stats, tables, tail=True)

    pos = c.pos[idx]
    hdr = c.header[idx]
    is_v2 = hdr == HEADER_V2
    frames = Frames(
        start=start,
        size=c.size[idx],
        header=hdr,
        payload_len=c.payload_len[idx],
        msgid=c.msgid[idx],
        sysid=buf[pos + np.where(is_v2, 5, 3)],
        compid=buf[pos + np.where(is_v2, 6, 4)],
        seq=buf[pos + np.where(is_v2, 4, 2)],
        signed=c.signed[idx],
        time_us=stamp,
    )
    return frames, stats


def contiguous_pairs(frames: Frames) -> int:
    """How many accepted records start exactly where the previous one ends."""
    if len(frames) < 2:
        return 0
    return int(np.count_nonzero(frames.start[1:] == frames.end[:-1]))
