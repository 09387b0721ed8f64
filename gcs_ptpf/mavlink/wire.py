"""MAVLink 2 frames packed, framed and checked with ``struct`` and a C CRC: the hot path.

The live loop receives a LOCAL_POSITION_NED (and telemetry it does not read) from every vehicle
each tick and sends each one SET_POSITION_TARGET_LOCAL_NED; the mock does the reverse for
hundreds of vehicles. pymavlink builds a Python object per message and parses byte by byte:
measured, that was half the ground station's CPU at N = 50 (docs/performance.md). Here a frame
is packed (:func:`pack_frame`, with MAVLink 2's trailing-zero payload trim) or framed and
CRC-checked (:func:`split_datagram`) with the layouts and CRC_EXTRA read from pymavlink's
dialect, so the two cannot drift apart; property tests hold the bytes to pymavlink's. What is
not hot (HEARTBEAT, COMMAND_ACK, garbage, signed or unknown frames) still goes to pymavlink.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from gcs_ptpf.crc import crc16
from gcs_ptpf.mavlink.header import HEADER_V1, HEADER_V2, MAGIC_V1, MAGIC_V2

_HEADER = struct.Struct("<BBBBBBBHB")  # magic len incompat compat seq sys comp msgid (24 bit)
_CRC = struct.Struct("<H")


class MessageSpec(NamedTuple):
    """Wire facts of one message type, read from pymavlink's dialect."""

    msgid: int
    crc_extra: int
    packer: struct.Struct
    length: int


def spec(msg_class: Any) -> MessageSpec:
    """Wire facts of a pymavlink message class (``mavlink2.MAVLink_<name>_message``)."""
    packer: struct.Struct = msg_class.unpacker
    return MessageSpec(msg_class.id, msg_class.crc_extra, packer, packer.size)


#: msgid -> (CRC_EXTRA, full payload length) of every message the dialect knows
KNOWN: dict[int, tuple[int, int]] = {
    msgid: (cls.crc_extra, cls.unpacker.size) for msgid, cls in mavlink2.mavlink_map.items()
}


def msgid(name: str) -> int:
    """The dialect's id of message ``name`` (e.g. "HEARTBEAT")."""
    value: int = getattr(mavlink2, f"MAVLINK_MSG_ID_{name.upper()}")
    return value


LOCAL_POSITION_NED = spec(mavlink2.MAVLink_local_position_ned_message)
SET_POSITION_TARGET_LOCAL_NED = spec(mavlink2.MAVLink_set_position_target_local_ned_message)


def pack_frame(ms: MessageSpec, seq: int, sysid: int, compid: int, *fields: Any) -> bytes:
    """``fields`` (in wire order) as one unsigned MAVLink 2 frame, exactly as pymavlink packs
    it: the payload's trailing zero bytes trimmed (at least one byte kept), CRC with CRC_EXTRA."""
    payload = ms.packer.pack(*fields).rstrip(b"\0") or b"\0"
    header = _HEADER.pack(MAGIC_V2, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                          ms.msgid & 0xFFFF, ms.msgid >> 16)
    body = header + payload
    return body + _CRC.pack(crc16(memoryview(body)[1:], ms.crc_extra))


class Frame(NamedTuple):
    """One complete, CRC-checked, unsigned MAVLink frame of a known message id (a NamedTuple:
    built for every frame received, it costs a third of a frozen dataclass)."""

    raw: bytes  # the frame's bytes (for the .tlog, or for pymavlink to decode)
    msgid: int
    sysid: int
    compid: int
    seq: int
    payload: bytes  # zero-padded to the message's full length (MAVLink 2 trims trailing zeros)


def split_datagram(data: bytes) -> Iterator[Frame | bytes]:
    """The frames of one datagram, in order: a :class:`Frame` for each complete, CRC-valid,
    unsigned frame of a known id; at the first thing that is not one (garbage, a CRC failure,
    a signed or unknown frame, a truncated tail) the rest of the datagram as raw bytes, for
    pymavlink to parse, classify and count."""
    pos, end = 0, len(data)
    while pos < end:
        magic = data[pos]
        if magic == MAGIC_V2 and end - pos >= HEADER_V2:
            n, iflags, header = data[pos + 1], data[pos + 2], HEADER_V2
            msgid = data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
        elif magic == MAGIC_V1 and end - pos >= HEADER_V1:
            n, iflags, header, msgid = data[pos + 1], 0, HEADER_V1, data[pos + 5]
        else:
            yield data[pos:]
            return
        known = KNOWN.get(msgid)
        size = header + n + 2
        if known is None or iflags or n > known[1] or end - pos < size:
            yield data[pos:]
            return
        frame = data[pos : pos + size]
        if frame[-2] | frame[-1] << 8 != crc16(frame[1 : size - 2], known[0]):
            yield data[pos:]
            return
        if header == HEADER_V2:
            seq, sysid, compid = frame[4], frame[5], frame[6]
        else:
            seq, sysid, compid = frame[2], frame[3], frame[4]
        payload = frame[header : header + n]
        if n < known[1]:
            payload += bytes(known[1] - n)
        yield Frame(frame, msgid, sysid, compid, seq, payload)
        pos += size


_SETPOINT = struct.Struct("<BBBBBBBHB" + SET_POSITION_TARGET_LOCAL_NED.packer.format[1:])
_SETPOINT_EXTRA = bytes((SET_POSITION_TARGET_LOCAL_NED.crc_extra,))
_SETPOINT_ID = SET_POSITION_TARGET_LOCAL_NED.msgid


def pack_accel_setpoint(seq: int, sysid: int, compid: int, target_system: int, time_boot_ms: int,
                        frame: int, type_mask: int, ax: float, ay: float, az: float) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED with acceleration only (position, velocity, yaw zero):
    :func:`pack_frame` in one ``struct`` call, for the loop's one message per vehicle and tick.
    Its payload ends with ``coordinate_frame`` (>= 1), so nothing is trimmed."""
    if frame < 1:
        raise ValueError(f"coordinate_frame {frame}: a zero last byte would be trimmed, use pack_frame")
    body = _SETPOINT.pack(MAGIC_V2, SET_POSITION_TARGET_LOCAL_NED.length, 0, 0, seq & 0xFF, sysid,
                          compid, _SETPOINT_ID, 0, time_boot_ms & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0,
                          0.0, 0.0, ax, ay, az, 0.0, 0.0, type_mask, target_system, 1, frame)
    return body + _CRC.pack(crc16(body[1:] + _SETPOINT_EXTRA))


def pack_setpoint(seq: int, sysid: int, compid: int, target_system: int, time_boot_ms: int,
                  frame: int, type_mask: int, pos: tuple[float, float, float],
                  vel: tuple[float, float, float], acc: tuple[float, float, float]) -> bytes:
    """SET_POSITION_TARGET_LOCAL_NED with position, velocity and acceleration fields (the
    ``type_mask`` says which the autopilot uses): as :func:`pack_accel_setpoint`."""
    if frame < 1:
        raise ValueError(f"coordinate_frame {frame}: a zero last byte would be trimmed, use pack_frame")
    body = _SETPOINT.pack(MAGIC_V2, SET_POSITION_TARGET_LOCAL_NED.length, 0, 0, seq & 0xFF, sysid,
                          compid, _SETPOINT_ID, 0, time_boot_ms & 0xFFFFFFFF, pos[0], pos[1], pos[2],
                          vel[0], vel[1], vel[2], acc[0], acc[1], acc[2], 0.0, 0.0, type_mask,
                          target_system, 1, frame)
    return body + _CRC.pack(crc16(body[1:] + _SETPOINT_EXTRA))


def decode_local_position_ned(payload: bytes) -> tuple[int, tuple[float, float, float],
                                                       tuple[float, float, float]]:
    """time_boot_ms, (x, y, z), (vx, vy, vz) of a full-length LOCAL_POSITION_NED payload."""
    t, x, y, z, vx, vy, vz = LOCAL_POSITION_NED.packer.unpack(payload)
    return t, (x, y, z), (vx, vy, vz)
