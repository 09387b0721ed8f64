"""CRC-16/MCRF4XX (MAVLink's "X.25" checksum), scalar and vectorised over many packets.

MAVLink checksums the packet from the byte after the magic through the end of the payload, then
one more byte: the message's CRC_EXTRA (a hash of its field layout), so a packet decoded with
the wrong layout fails the check. Reflected polynomial 0x8408, initial value 0xFFFF, no final
xor. The scalar form is C (fastcrc, else a ``binascii`` identity); the table form
``crc = (crc >> 8) ^ T[(crc ^ byte) & 0xFF]`` is five numpy operations per byte position,
applied to a whole column of same-length packets at once (the .tlog reader).
"""

from __future__ import annotations

import binascii
from collections.abc import Callable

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
#: bit-reversed bytes: MCRF4XX is CRC-CCITT (poly 0x1021) on reflected bits
_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def crc16_hqx(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` from ``crc`` with the standard library only.

    ``binascii.crc_hqx`` (C) computes the unreflected CRC-CCITT; over the bit-reversed bytes,
    from the bit-reversed start value and bit-reversed at the end, it is MCRF4XX (~0.6 us a
    frame)."""
    return _rev16(binascii.crc_hqx(data.translate(_REV8), _rev16(crc)))


_scalar_crc: Callable[[bytes, int], int]
try:  # fastcrc (Rust), which pymavlink itself depends on and prefers: ~0.2 us a frame
    from fastcrc.crc16 import mcrf4xx as _scalar_crc
except ImportError:  # pragma: no cover - depends on the environment
    _scalar_crc = crc16_hqx


def crc16(data: bytes | bytearray | memoryview, extra: int | None = None, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` continuing from ``crc``, then of the ``extra`` byte when given
    (MAVLink's CRC_EXTRA): fastcrc when installed, else :func:`crc16_hqx`; both are C."""
    buf = bytes(data) if extra is None else bytes(data) + bytes((extra,))
    return int(_scalar_crc(buf, crc))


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
