"""MAVLink 2 message signing: the key file, and signing frames packed outside pymavlink.

A signed MAVLink 2 frame has bit 0 of ``incompat_flags`` set (the CRC covers that header) and a
13-byte block after the CRC: ``link_id`` (1 byte), ``timestamp`` (6 bytes, little endian, units
of 10 us since 2015-01-01 00:00 UTC, strictly increasing per link) and the first 6 bytes of
``sha256(secret_key + frame up to the CRC + link_id + timestamp)``. A receiver with the key
refuses unsigned frames, bad signatures and timestamps not newer than the last one of that
stream ``(link_id, system, component)`` (replays); pymavlink implements the receiving side
(``mav.signing``, ``setup_signing``), :func:`sign_frames` the sending side for frames packed by
:mod:`gcs_ptpf.mavlink.wire`, byte for byte as pymavlink would sign them.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import struct
import time
from pathlib import Path

from gcs_ptpf.crc import crc16
from gcs_ptpf.mavlink.header import CRC_BYTES, HEADER_V2, IFLAG_SIGNED, MAGIC_V2, SIGNATURE_BYTES
from gcs_ptpf.mavlink.wire import KNOWN

KEY_BYTES = 32
EPOCH_2015 = 1420070400
_CRC = struct.Struct("<H")


def load_signing_key(path: str | Path, what: str = "signing key") -> bytes:
    """The 32-byte key in file ``path``: 64 hex digits or base64 (whitespace ignored), or the
    raw 32 bytes. ValueError naming ``what`` and the problem otherwise."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"{what} {str(p)!r}: cannot read it ({exc.strerror or exc})") from exc
    text = data.strip()
    if len(data) == KEY_BYTES and not _is_text_key(text):
        return data
    s = b"".join(text.split())
    if len(s) == 2 * KEY_BYTES:
        try:
            return binascii.unhexlify(s)
        except binascii.Error:
            pass
    try:
        key = base64.b64decode(s, validate=True)
    except (binascii.Error, ValueError):
        key = b""
    if len(key) == KEY_BYTES:
        return key
    raise ValueError(f"{what} {str(p)!r}: expected a 32-byte key as 64 hex digits or base64, "
                     f"got {len(data)} bytes that are neither")


def _is_text_key(s: bytes) -> bool:
    try:
        t = s.decode("ascii")
    except UnicodeDecodeError:
        return False
    return t.isprintable()


def timestamp_now() -> int:
    """The signing clock now: 10 us units since 2015-01-01 (what pymavlink starts from)."""
    return int(max(time.time() - EPOCH_2015, 0.0) * 100_000)


def sign_frames(buf: bytes, key: bytes, link_id: int, timestamp: int) -> tuple[bytes, int]:
    """Every unsigned MAVLink 2 frame of ``buf`` (one frame or several back to back) signed,
    timestamps ``timestamp + 1``, ``+ 2`` ...; returns the bytes and the last timestamp used.
    MAVLink 1 frames, frames already signed, unknown ids and trailing garbage pass unchanged."""
    out = bytearray()
    pos, end = 0, len(buf)
    while pos < end:
        if buf[pos] != MAGIC_V2 or end - pos < 12:
            out += buf[pos:]
            break
        n, iflags = buf[pos + 1], buf[pos + 2]
        size = HEADER_V2 + n + CRC_BYTES + (SIGNATURE_BYTES if iflags & IFLAG_SIGNED else 0)
        msgid = buf[pos + 7] | buf[pos + 8] << 8 | buf[pos + 9] << 16
        known = KNOWN.get(msgid)
        if end - pos < size or iflags & IFLAG_SIGNED or known is None:
            out += buf[pos : pos + size]
            pos += size
            continue
        frame = bytearray(buf[pos : pos + size - 2])
        frame[2] = iflags | IFLAG_SIGNED
        frame += _CRC.pack(crc16(memoryview(frame)[1:], known[0]))
        timestamp += 1
        frame.append(link_id & 0xFF)
        frame += timestamp.to_bytes(6, "little")
        frame += hashlib.sha256(key + bytes(frame)).digest()[:6]
        out += frame
        pos += size
    return bytes(out), timestamp


def mission_signing_key(path_text: str, mission_source: str) -> bytes | None:
    """``flight.signing_key`` (a file path, relative to the mission file's folder) -> the key;
    None when not set. ValueError naming the field otherwise."""
    if not path_text:
        return None
    p = Path(path_text).expanduser()
    src = Path(mission_source)
    if not p.is_absolute() and src.is_file():
        p = src.parent / p
    return load_signing_key(p, "flight.signing_key")
