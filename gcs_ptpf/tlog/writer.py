"""Record a two-way telemetry log in the standard .tlog format.

Each record is the 8-byte big-endian microsecond Unix time of the message followed by its raw
MAVLink packet, exactly as QGroundControl and MAVProxy write them, so MAVExplorer, QGC and
``pymavlink.mavutil.mavlink_connection(path)`` read the result. The live loop calls ``write``
with the bytes of every packet it receives and every packet it sends, from any thread.

Durable: what is written reaches the operating system at least every ``flush_interval`` (0.1 s,
from ``write`` and from a background thread when nothing is written), so a ground station killed
outright (SIGKILL, a crash) leaves a log complete to within that interval; ``close`` flushes
and fsyncs.
"""

from __future__ import annotations

import contextlib
import os
import struct
import threading
import time
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from gcs_ptpf.tlog.framing import (
    HEADER_V1,
    HEADER_V2,
    IFLAG_SIGNED,
    MAGIC_V1,
    MAGIC_V2,
    SIGNATURE_BYTES,
)

_STAMP = struct.Struct(">Q")


def packet_length(packet: bytes | bytearray | memoryview) -> int:
    """The length a MAVLink packet declares in its header (ValueError if it is not one)."""
    if len(packet) < 2 or packet[0] not in (MAGIC_V1, MAGIC_V2):
        raise ValueError("not a MAVLink packet: it must start with 0xFE (v1) or 0xFD (v2)")
    if packet[0] == MAGIC_V1:
        return HEADER_V1 + packet[1] + 2
    if len(packet) < 3:
        raise ValueError("MAVLink 2 packet shorter than its header")
    sig = SIGNATURE_BYTES if packet[2] & IFLAG_SIGNED else 0
    return HEADER_V2 + packet[1] + 2 + sig


class TlogWriter:
    """Append records to a .tlog, buffered; a context manager that closes (and flushes) on exit.

    ``write(packet, time_us)`` checks that ``packet`` is exactly one MAVLink packet (its
    declared length matches) and stamps it with ``time_us`` or the current Unix time. Several
    packets received in one datagram must be written one by one.
    """

    def __init__(
        self, path: str | Path, *, append: bool = False, buffer_size: int = 1 << 16,
        flush_interval: float | None = 0.1,
    ) -> None:
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "ab" if append else "wb", buffering=buffer_size)  # noqa: SIM115
        self._lock = threading.Lock()
        self.records = 0
        self.flush_interval = flush_interval
        self._flushed = time.monotonic()
        self._dirty = False
        self._done = threading.Event()
        self._flusher: threading.Thread | None = None
        if flush_interval is not None:
            self._flusher = threading.Thread(target=self._flush_loop, name="tlog-flush", daemon=True)
            self._flusher.start()

    def _flush_loop(self) -> None:
        """Flush what ``write`` left in the buffer when no further write came to flush it."""
        assert self.flush_interval is not None
        while not self._done.wait(self.flush_interval / 2):
            if self._dirty and time.monotonic() - self._flushed >= self.flush_interval / 2:
                self.flush()

    def write(self, packet: bytes | bytearray | memoryview, time_us: int | None = None) -> None:
        n = packet_length(packet)
        if n != len(packet):
            raise ValueError(f"MAVLink packet declares {n} bytes but {len(packet)} were given")
        stamp = time.time_ns() // 1000 if time_us is None else int(time_us)
        if not 0 <= stamp < 1 << 64:
            raise ValueError(f"time_us must fit in an unsigned 64-bit integer, got {stamp}")
        record = _STAMP.pack(stamp) + bytes(packet)
        with self._lock:
            if self._file.closed:
                raise ValueError(f"{self.path}: writer is closed")
            self._file.write(record)
            self.records += 1
            self._dirty = True
            if self.flush_interval is not None:
                now = time.monotonic()
                if now - self._flushed >= self.flush_interval:
                    self._file.flush()
                    self._flushed, self._dirty = now, False

    def write_message(self, msg: Any, time_us: int | None = None, mav: Any = None) -> None:
        """Write a pymavlink message: its bytes as received or packed, else packed with ``mav``."""
        buf = msg.get_msgbuf()
        if not buf:
            if mav is None:
                raise ValueError(f"{msg.get_type()} was never packed or received: pass mav=")
            buf = msg.pack(mav)
        self.write(buf, time_us)

    def flush(self) -> None:
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                self._flushed, self._dirty = time.monotonic(), False

    def close(self) -> None:
        """Flush, fsync (the log survives a power cut after this) and close."""
        self._done.set()
        with self._lock:
            if not self._file.closed:
                self._file.flush()
                with contextlib.suppress(OSError):  # a pipe or a file system without fsync
                    os.fsync(self._file.fileno())
                self._file.close()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(1.0)

    @property
    def closed(self) -> bool:
        return self._file.closed

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
