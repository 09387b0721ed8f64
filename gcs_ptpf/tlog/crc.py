"""CRC-16/MCRF4XX (MAVLink's "X.25" checksum), scalar and vectorised over many packets.

MAVLink checksums the packet from the byte after the magic through the end of the payload, then
one more byte: the message's CRC_EXTRA (a hash of its field layout), so a packet decoded with
the wrong layout fails the check. Reflected polynomial 0x8408, initial value 0xFFFF, no final
xor. The table form ``crc = (crc >> 8) ^ T[(crc ^ byte) & 0xFF]`` is five numpy operations per
byte position, applied to a whole column of same-length packets at once.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def _table() -> NDArray[np.uint16]:
    table = np.zeros(256, dtype=np.uint16)
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
        table[i] = crc
    return table


TABLE: NDArray[np.uint16] = _table()
_TABLE_LIST: list[int] = TABLE.tolist()


def crc16(data: bytes | bytearray | memoryview, extra: int | None = None) -> int:
    """CRC-16/MCRF4XX of ``data``, then of the ``extra`` byte when given (MAVLink's CRC_EXTRA)."""
    crc = 0xFFFF
    table = _TABLE_LIST
    for b in bytes(data):
        crc = (crc >> 8) ^ table[(crc ^ b) & 0xFF]
    if extra is not None:
        crc = (crc >> 8) ^ table[(crc ^ extra) & 0xFF]
    return crc


def crc16_columns(
    columns: NDArray[np.uint8], extra: NDArray[np.uint8] | None = None
) -> NDArray[np.uint16]:
    """CRC of many equal-length byte strings at once.

    ``columns`` is ``(L, n)``: byte position by packet (row ``j`` holds byte ``j`` of every
    packet, contiguous, so each step streams one row). ``extra`` is ``(n,)``, one CRC_EXTRA byte
    per packet. Returns the ``n`` checksums.
    """
    cols = np.asarray(columns, dtype=np.uint8)
    n = cols.shape[1]
    crc = np.full(n, 0xFFFF, dtype=np.uint16)
    idx = np.empty(n, dtype=np.uint16)
    for row in cols:
        np.bitwise_and(crc, 0xFF, out=idx)
        np.bitwise_xor(idx, row, out=idx)
        np.right_shift(crc, 8, out=crc)
        np.bitwise_xor(crc, TABLE[idx], out=crc)
    if extra is not None:
        np.bitwise_and(crc, 0xFF, out=idx)
        np.bitwise_xor(idx, np.asarray(extra, dtype=np.uint8), out=idx)
        np.right_shift(crc, 8, out=crc)
        np.bitwise_xor(crc, TABLE[idx], out=crc)
    return crc
