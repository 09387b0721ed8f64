"""Message layouts and CRC_EXTRA bytes, taken from pymavlink's ``ardupilotmega`` dialect.

``ardupilotmega`` includes ``common``, so one table serves PX4 and ArduPilot alike, and its
CRC_EXTRA values are those MAVLink 1 ArduPilot logs were written with. Each message's payload
layout becomes a packed little-endian numpy dtype in wire order (fields sorted by size, then the
MAVLink 2 extension fields), built from pymavlink's own ``struct`` format so the two can never
disagree.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import cache

import numpy as np
from numpy.typing import NDArray

_STRUCT_TO_NUMPY = {
    "B": "u1", "b": "i1", "H": "u2", "h": "i2", "I": "u4", "i": "i4",
    "Q": "u8", "q": "i8", "f": "f4", "d": "f8", "c": "S1",
}  # fmt: skip
_TOKEN = re.compile(r"(\d*)([a-zA-Z])")


@dataclass(frozen=True)
class MessageSpec:
    """One message type: id, name, CRC_EXTRA, full payload length and numpy layout."""

    msgid: int
    name: str
    crc_extra: int
    length: int
    fieldnames: tuple[str, ...]
    dtype: np.dtype

    @property
    def has_boot_time(self) -> bool:
        return "time_boot_ms" in self.fieldnames


def dtype_from_struct(fmt: str, names: list[str]) -> np.dtype:
    """A packed little-endian numpy dtype from a ``struct`` format and the wire-order names."""
    if not fmt.startswith("<"):
        raise ValueError(f"expected a little-endian struct format, got {fmt!r}")
    tokens = _TOKEN.findall(fmt[1:])
    if len(tokens) != len(names):
        raise ValueError(f"format {fmt!r} has {len(tokens)} fields, names {len(names)}")
    fields: list[tuple] = []
    for (count, code), name in zip(tokens, names, strict=True):
        n = int(count) if count else 1
        if code == "s":
            fields.append((name, f"S{n}"))
        elif n == 1:
            fields.append((name, "<" + _STRUCT_TO_NUMPY[code]))
        else:
            fields.append((name, "<" + _STRUCT_TO_NUMPY[code], (n,)))
    return np.dtype(fields)


@cache
def specs() -> dict[int, MessageSpec]:
    """Every message of the dialect, by id."""
    from pymavlink.dialects.v20 import ardupilotmega as mav

    out: dict[int, MessageSpec] = {}
    for msgid, cls in mav.mavlink_map.items():
        names = list(cls.ordered_fieldnames)
        dtype = dtype_from_struct(cls.unpacker.format, names)
        if dtype.itemsize != cls.unpacker.size:  # pragma: no cover - a pymavlink change
            raise RuntimeError(f"layout of {cls.msgname} disagrees with pymavlink")
        out[msgid] = MessageSpec(
            msgid=msgid,
            name=cls.msgname,
            crc_extra=cls.crc_extra,
            length=cls.unpacker.size,
            fieldnames=tuple(names),
            dtype=dtype,
        )
    return out


@cache
def ids_by_name() -> dict[str, int]:
    return {s.name: i for i, s in specs().items()}


def msgid_of(name_or_id: str | int) -> int:
    """The message id for a name (``"LOCAL_POSITION_NED"``) or an id; KeyError if unknown."""
    if isinstance(name_or_id, int):
        if name_or_id not in specs():
            raise KeyError(f"unknown MAVLink message id {name_or_id}")
        return name_or_id
    try:
        return ids_by_name()[name_or_id.upper()]
    except KeyError:
        raise KeyError(f"unknown MAVLink message {name_or_id!r}") from None


@dataclass(frozen=True)
class LookupTables:
    """Sorted known ids with their CRC_EXTRA and full length, for vectorised lookups."""

    ids: NDArray[np.int64]
    crc_extra: NDArray[np.uint8]
    length: NDArray[np.int64]

    def find(self, msgid: NDArray[np.int64]) -> tuple[NDArray[np.bool_], NDArray[np.intp]]:
        """For each id: whether it is known and its position in the tables (0 when unknown)."""
        pos = np.searchsorted(self.ids, msgid)
        pos = np.minimum(pos, len(self.ids) - 1)
        return self.ids[pos] == msgid, pos


@cache
def lookup_tables() -> LookupTables:
    items = sorted(specs().items())
    return LookupTables(
        ids=np.array([i for i, _ in items], dtype=np.int64),
        crc_extra=np.array([s.crc_extra for _, s in items], dtype=np.uint8),
        length=np.array([s.length for _, s in items], dtype=np.int64),
    )
