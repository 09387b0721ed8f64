"""MAVLink 2 framing for the mock: a fast path for the hot messages, pymavlink for the rest.

pymavlink's encoder costs 20-40 us per message, which is most of the budget at 1000 vehicles
times 10 Hz. The hot messages (LOCAL_POSITION_NED, HEARTBEAT, ATTITUDE, ...) are therefore
struct-packed by :func:`gcs_ptpf.mavlink.wire.pack_frame` (the ground station's codec) with
the same wire format, MAVLink 2 payload truncation and CRC_EXTRA taken from pymavlink's
dialect, so they cannot drift from it; the tests decode both with pymavlink and compare.
Incoming SET_POSITION_TARGET_LOCAL_NED (84), the one message that arrives at the stream rate,
is fast-parsed the same way; every other datagram goes through pymavlink's parser.

Each vehicle owns one :class:`Framer` (its system id, component id and sequence number; the
fast path and pymavlink share that sequence counter) and one pymavlink parser per peer.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.mavlink.wire import MAGIC_V2, Frame, MessageSpec, pack_frame, spec, split_datagram

_crc16: Callable[[bytes, int], int]
try:  # the C CRC the ground station's codec uses too (gcs_ptpf.crc), called without its wrapper
    from fastcrc.crc16 import mcrf4xx as _crc16
except ImportError:  # pragma: no cover - depends on the environment
    from gcs_ptpf.crc import crc16_hqx as _crc16

LOCAL_POSITION_NED = spec(mavlink2.MAVLink_local_position_ned_message)
HEARTBEAT = spec(mavlink2.MAVLink_heartbeat_message)
ATTITUDE = spec(mavlink2.MAVLink_attitude_message)
GLOBAL_POSITION_INT = spec(mavlink2.MAVLink_global_position_int_message)
POSITION_TARGET_LOCAL_NED = spec(mavlink2.MAVLink_position_target_local_ned_message)
EXTENDED_SYS_STATE = spec(mavlink2.MAVLink_extended_sys_state_message)
SYS_STATUS = spec(mavlink2.MAVLink_sys_status_message)
COMMAND_ACK = spec(mavlink2.MAVLink_command_ack_message)
SET_POSITION_TARGET_LOCAL_NED = spec(mavlink2.MAVLink_set_position_target_local_ned_message)


class Framer:
    """One vehicle's MAVLink 2 sender: system/component id and the sequence number."""

    def __init__(self, sysid: int, compid: int = 1) -> None:
        self.sysid = sysid
        self.compid = compid
        # pymavlink object used for the slow path; its ``seq`` is the one sequence counter.
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def frame(self, ms: MessageSpec, *fields: Any) -> bytes:
        """Pack ``fields`` (in wire order) as one MAVLink 2 frame, payload truncated as required."""
        mav = self.mav
        frame = pack_frame(ms, mav.seq, self.sysid, self.compid, *fields)
        mav.seq = (mav.seq + 1) & 0xFF  # after packing: a field that does not pack skips no seq
        return frame

    def encode(self, msg: Any) -> bytes:
        """Pack a pymavlink message object (the slow path, for anything not hot)."""
        buf: bytes = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf


_HEADER = struct.Struct("<BBBBBBBHB")  # magic len incompat compat seq sys comp msgid (24 bit)
_CRC = struct.Struct("<H")


def frames_for(
    ms: MessageSpec, framers: Sequence[Framer], idx: Sequence[int],
    rows: Sequence[Sequence[Any]], lead: Sequence[int] | None = None,
) -> list[bytes]:
    """``Framer.frame(ms, *fields)`` for many vehicles: frame k is vehicle ``idx[k]``'s, with
    fields ``(lead[k], *rows[k])`` (or ``rows[k]``), byte for byte what :func:`pack_frame`
    gives, each vehicle's sequence number advanced. One tight loop instead of four calls per
    frame: telemetry is tens of thousands of frames a second at 1000 vehicles."""
    pack = ms.packer.pack
    header = _HEADER.pack
    crc = _CRC.pack
    extra = bytes((ms.crc_extra,))
    lo, hi = ms.msgid & 0xFFFF, ms.msgid >> 16
    out = []
    firsts: Sequence[Any] = lead if lead is not None else [None] * len(idx)
    for i, first, r in zip(idx, firsts, rows, strict=True):
        fr = framers[i]
        mav = fr.mav
        seq = mav.seq
        payload = (pack(*r) if lead is None else pack(first, *r)).rstrip(b"\0") or b"\0"
        body = header(MAGIC_V2, len(payload), 0, 0, seq, fr.sysid, fr.compid, lo, hi) + payload
        out.append(body + crc(_crc16(body[1:] + extra, 0xFFFF)))
        mav.seq = (seq + 1) & 0xFF  # after packing, as Framer.frame
    return out


def new_parser() -> Any:
    """A pymavlink MAVLink 2 parser that reports bad data instead of raising."""
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


class SetpointFields(NamedTuple):
    """SET_POSITION_TARGET_LOCAL_NED (84) fields, plus the sender's ids."""

    src_system: int
    src_component: int
    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float
    yaw: float
    yaw_rate: float
    type_mask: int
    target_system: int
    target_component: int
    coordinate_frame: int


_SP = SET_POSITION_TARGET_LOCAL_NED
_SP_ID = _SP.msgid.to_bytes(3, "little")
_SP_FULL = 10 + _SP.length + 2  # header, payload, CRC
_SP_EXTRA = bytes((_SP.crc_extra,))


def fast_setpoint(buf: bytes) -> SetpointFields | None:
    """Decode ``buf`` if it is exactly one valid, unsigned MAVLink 2 frame of id 84, else None.

    Framing and CRC are the ground station's (:func:`gcs_ptpf.mavlink.wire.split_datagram`).
    None means "not handled here": the caller feeds the datagram to pymavlink's parser, which
    also classifies and counts anything malformed.
    """
    if len(buf) < 12 or buf[0] != MAGIC_V2 or buf[7:10] != _SP_ID:  # cheap: most are not
        return None
    if len(buf) == _SP_FULL and buf[1] == _SP.length and buf[2] == 0:
        # The common case, a whole untruncated unsigned frame: the same checks, inline.
        if buf[63] | buf[64] << 8 != _crc16(buf[1:63] + _SP_EXTRA, 0xFFFF):
            return None
        return SetpointFields(buf[5], buf[6], *_SP.packer.unpack_from(buf, 10))
    f = next(split_datagram(buf), None)
    if not isinstance(f, Frame) or len(f.raw) != len(buf) or buf[1] == 0:
        return None
    return SetpointFields(f.sysid, f.compid, *_SP.packer.unpack(f.payload))


def setpoint_from_message(msg: Any) -> SetpointFields:
    """The same fields from a pymavlink-decoded SET_POSITION_TARGET_LOCAL_NED."""
    return SetpointFields(
        msg.get_srcSystem(), msg.get_srcComponent(), msg.time_boot_ms,
        msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz,
        msg.yaw, msg.yaw_rate, msg.type_mask, msg.target_system, msg.target_component,
        msg.coordinate_frame,
    )
