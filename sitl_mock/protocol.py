"""One vehicle's MAVLink endpoint: decode what arrives, answer the protocol, pass flight input on.

The vehicle (:mod:`sitl_mock.vehicle`) owns flight behaviour; this module owns everything a
ground station needs around it so that MAVSDK, QGroundControl, MAVProxy and pymavlink scripts
do not stall: COMMAND_ACK for every COMMAND_LONG/COMMAND_INT (UNSUPPORTED for what is not
implemented), MAV_CMD_REQUEST_MESSAGE, MAV_CMD_SET_MESSAGE_INTERVAL, TIMESYNC replies, the
parameter protocol, an empty mission list, and ArduPilot's REQUEST_DATA_STREAM.

Robustness: every datagram is first tried on the fast path for id 84, then fed to pymavlink's
parser in robust mode; bad CRCs, truncated frames and garbage become counts, unknown message
ids are counted, and any exception while decoding or handling one message is counted as bad
data instead of propagating. A UDP datagram is parsed on its own (a frame never spans two
datagrams), so a truncated frame cannot swallow the start of the next datagram.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sitl_mock import telemetry as tm
from sitl_mock import wire
from sitl_mock.links import LinkCounters
from sitl_mock.mavdefs import ACCEPTED, DENIED, UNSUPPORTED
from sitl_mock.setpoints import Kin
from sitl_mock.vehicle import MockVehicle

CMD_PREFLIGHT_REBOOT_SHUTDOWN = 246
CMD_GET_HOME_POSITION = 410
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520

MAV_MISSION_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

# ArduPilot REQUEST_DATA_STREAM groups -> the streams they drive here.
_DATA_STREAMS: dict[int, tuple[int, ...]] = {
    2: (tm.SYS_STATUS, tm.GPS_RAW_INT, tm.EXTENDED_SYS_STATE),  # EXTENDED_STATUS
    6: (tm.GLOBAL_POSITION_INT, tm.LOCAL_POSITION_NED),  # POSITION
    10: (tm.ATTITUDE,),  # EXTRA1
}


def _reset(parser: Any) -> None:
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


#: what PX4 (MavlinkSignControl) and ArduPilot (accept_unsigned_callback) take unsigned with a
#: key set: a telemetry radio's own RADIO_STATUS
_UNSIGNED_OK = frozenset({mavlink2.MAVLINK_MSG_ID_RADIO_STATUS})


def _accept_unsigned(_mav: Any, msgid: int) -> bool:
    return msgid in _UNSIGNED_OK


class Endpoint:
    """Handles one vehicle's incoming MAVLink and sends the answers."""

    def __init__(
        self,
        index: int,
        vehicle: MockVehicle,
        framer: wire.Framer,
        encoder: tm.TelemetryEncoder,
        streams: tm.StreamTable,
        counters: LinkCounters,
        send: Callable[[int, bytes], None],
        kin: Callable[[int], Kin],
        state: Callable[[], tuple[NDArray, NDArray, NDArray, NDArray, NDArray]],
        reboot: Callable[[int], None],
    ) -> None:
        self.index = index
        self.vehicle = vehicle
        self.framer = framer
        self.encoder = encoder
        self.streams = streams
        self.counters = counters
        self._send_raw = send
        self._kin = kin
        self._state = state  # (P, Q, A, yaw, yaw_rate) of the whole swarm
        self._reboot = reboot
        self.parser = wire.new_parser()
        self.gcs_heartbeats = 0
        self.signing_key: bytes | None = None
        self._stream_timestamps: dict[tuple[int, int, int], int] = {}

    def set_signing(self, key: bytes | None) -> None:
        """Verify incoming frames like PX4/ArduPilot with a key set: unsigned frames (but
        RADIO_STATUS, which both accept from a radio) and bad or replayed signatures refused
        and counted. One replay record per vehicle, whatever the transport or client."""
        self.signing_key = key
        self._stream_timestamps = {}
        self._sign_parser(self.parser)

    def _sign_parser(self, parser: Any) -> None:
        sg = parser.signing
        if self.signing_key is None:
            sg.secret_key, sg.allow_unsigned_callback = None, None
            return
        from gcs_ptpf.mavlink.signing import timestamp_now

        sg.secret_key = self.signing_key
        sg.sign_outgoing = False  # what it sends is signed by the swarm's FrameSigner
        sg.allow_unsigned_callback = _accept_unsigned
        sg.stream_timestamps = self._stream_timestamps
        sg.timestamp = max(sg.timestamp, timestamp_now())

    def send(self, buf: bytes) -> None:
        self._send_raw(self.index, buf)

    # --- input --------------------------------------------------------------------------------

    def on_datagram(self, data: bytes, t: float) -> None:
        """One UDP datagram: a complete set of frames, parsed on its own."""
        c = self.counters
        c.rx_datagrams += 1
        c.rx_bytes += len(data)
        f = wire.fast_setpoint(data) if self.signing_key is None else None  # fast path: unsigned
        if f is not None:
            c.rx_messages += 1
            self.vehicle.handle_setpoint(f, t, self._kin(self.index))
            return
        for msg in self.parse(self.parser, data):
            self.dispatch(msg, t)
        if self.parser.buf_len() > 0:
            c.rx_bad += 1  # a truncated frame at the end of the datagram
        _reset(self.parser)

    def parse(self, parser: Any, data: bytes) -> list[Any]:
        """Decode ``data`` with ``parser`` (which may keep a partial frame: TCP streams)."""
        sg = parser.signing
        if self.signing_key is not None and sg.secret_key is not self.signing_key:
            self._sign_parser(parser)  # a TCP client's parser, new
        bad0, rej0 = sg.badsig_count, sg.reject_count
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:
            self.counters.rx_bad += 1
            _reset(parser)
            return []
        if self.signing_key is not None and sg.reject_count != rej0:
            bad = sg.badsig_count - bad0
            self.counters.rx_bad_signature += bad
            self.counters.rx_unsigned += sg.reject_count - rej0 - bad
            msgs = [m for m in msgs if not (isinstance(m, mavlink2.MAVLink_bad_data)
                                            and "signature" in str(getattr(m, "reason", "")))]
        return msgs

    def dispatch(self, msg: Any, t: float) -> None:
        """Act on one decoded message; never raises."""
        c = self.counters
        if isinstance(msg, mavlink2.MAVLink_bad_data):
            c.rx_bad += 1
            return
        if isinstance(msg, mavlink2.MAVLink_unknown):
            c.rx_unknown += 1
            return
        c.rx_messages += 1
        handler = self._handlers.get(msg.get_msgId())
        if handler is None:
            c.rx_unhandled += 1
            return
        try:
            handler(self, msg, t)
        except Exception:
            c.rx_bad += 1

    # --- handlers -----------------------------------------------------------------------------

    def _setpoint(self, msg: Any, t: float) -> None:
        self.vehicle.handle_setpoint(wire.setpoint_from_message(msg), t, self._kin(self.index))

    def _targeted(self, target_system: int, target_component: int) -> bool:
        v = self.vehicle
        return target_system in (0, v.sysid) and target_component in (0, v.compid)

    def _command_long(self, msg: Any, t: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(msg, msg.command, p, msg.target_system, msg.target_component, t)

    def _command_int(self, msg: Any, t: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(msg, msg.command, p, msg.target_system, msg.target_component, t)

    def _command(
        self, msg: Any, command: int, p: tuple[float, ...], ts: int, tc: int, t: float
    ) -> None:
        if not self._targeted(ts, tc):
            # PX4 rejects commands addressed to another system it has not seen: FAILED.
            self.ack(msg, command, MAV_RESULT_FAILED)
            return
        result = self.vehicle.handle_command(command, p, t, self._kin(self.index))
        if result is None:
            result = self._protocol_command(command, p, t)
        if result == UNSUPPORTED:
            self.vehicle.counters.commands_unsupported += 1
        self.ack(msg, command, result)

    def ack(self, msg: Any, command: int, result: int) -> None:
        self.send(self.framer.frame(
            wire.COMMAND_ACK, command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        ))

    def _protocol_command(self, command: int, p: tuple[float, ...], t: float) -> int:
        i = self.index
        if command == CMD_REQUEST_MESSAGE:
            return ACCEPTED if self.send_message(_int(p[0]), t) else UNSUPPORTED
        if command == CMD_SET_MESSAGE_INTERVAL:
            msgid = _int(p[0])
            us = p[1]
            if us != us:
                return DENIED
            interval = None if us == 0 else (math.inf if us < 0 else us * 1e-6)
            return ACCEPTED if self.streams.set_interval(i, msgid, interval, t) else UNSUPPORTED
        if command == CMD_GET_MESSAGE_INTERVAL:
            msgid = _int(p[0])
            iv = self.streams.get_interval(i, msgid)
            us = 0 if iv is None else (-1 if math.isinf(iv) else round(iv * 1e6))
            self.send(self.framer.encode(self.framer.mav.message_interval_encode(msgid, us)))
            return ACCEPTED
        if command == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send(self.encoder.autopilot_version(i))
            return ACCEPTED
        if command == CMD_GET_HOME_POSITION:
            self.send(self.encoder.home_position(i, t))
            return ACCEPTED
        if command == CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            if _int(p[0]) != 1:
                return UNSUPPORTED
            if self.vehicle.armed:
                return DENIED
            self._reboot(i)
            return ACCEPTED
        return UNSUPPORTED

    def send_message(self, msgid: int, t: float) -> bool:
        """Send one message now (MAV_CMD_REQUEST_MESSAGE); False if the mock cannot make it."""
        i = self.index
        enc = self.encoder
        if msgid == tm.AUTOPILOT_VERSION:
            self.send(enc.autopilot_version(i))
        elif msgid == tm.HEARTBEAT:
            self.send(enc.heartbeat(i))
        elif msgid == tm.HOME_POSITION:
            self.send(enc.home_position(i, t))
        elif msgid == tm.GPS_GLOBAL_ORIGIN:
            self.send(enc.gps_global_origin(i, t))
        elif msgid in self.streams.row:
            frames = self._stream_frames(msgid, t)
            if frames is None:
                return False
            for b in frames:
                self.send(b)
        else:
            return False
        return True

    def _stream_frames(self, msgid: int, t: float) -> list[bytes] | None:
        idx = np.array([self.index])
        out = [b for _, b in self.encoder.encode(msgid, idx, t, *self._state())]
        return out or None

    def _set_mode(self, msg: Any, t: float) -> None:
        if msg.target_system not in (0, self.vehicle.sysid):
            return
        command, result = self.vehicle.handle_set_mode_message(
            msg.base_mode, msg.custom_mode, t, self._kin(self.index)
        )
        self.ack(msg, command, result)

    def _heartbeat(self, msg: Any, t: float) -> None:
        self.gcs_heartbeats += 1

    def _timesync(self, msg: Any, t: float) -> None:
        if msg.tc1 == 0:
            now_ns = int((t - self.vehicle.boot_time) * 1e9)
            self.send(self.framer.encode(self.framer.mav.timesync_encode(now_ns, msg.ts1)))

    def _param_request_list(self, msg: Any, t: float) -> None:
        if not self._targeted(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        for k, p in enumerate(params):
            self._param_value(p.name, k)

    def _param_request_read(self, msg: Any, t: float) -> None:
        if not self._targeted(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        if msg.param_index >= 0:
            p = params.by_index(msg.param_index)
        else:
            p = params.lookup(_param_name(msg.param_id))
        if p is not None:
            self._param_value(p.name, params.index(p.name))

    def _param_set(self, msg: Any, t: float) -> None:
        if not self._targeted(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        name = _param_name(msg.param_id)
        value = params.decode(name, msg.param_value, msg.param_type)
        if params.set(name, value):
            self._param_value(name, params.index(name))
        else:
            self.counters.rx_unhandled += 1

    def _param_value(self, name: str, index: int) -> None:
        params = self.vehicle.params
        p = params.lookup(name)
        assert p is not None
        f = self.framer
        self.send(f.encode(f.mav.param_value_encode(
            name.encode(), params.encode(p), p.kind, len(params), index
        )))

    def _mission_request_list(self, msg: Any, t: float) -> None:
        if not self._targeted(msg.target_system, msg.target_component):
            return
        f = self.framer
        self.send(f.encode(f.mav.mission_count_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0)
        )))

    def _mission_count(self, msg: Any, t: float) -> None:
        if not self._targeted(msg.target_system, msg.target_component):
            return
        f = self.framer
        self.send(f.encode(f.mav.mission_ack_encode(
            msg.get_srcSystem(), msg.get_srcComponent(), MAV_MISSION_UNSUPPORTED,
            getattr(msg, "mission_type", 0),
        )))

    def _request_data_stream(self, msg: Any, t: float) -> None:
        if self.vehicle.dialect != "ardupilot" or not self._targeted(
            msg.target_system, msg.target_component
        ):
            self.counters.rx_unhandled += 1
            return
        rate = msg.req_message_rate
        interval = 1.0 / rate if (msg.start_stop and rate > 0) else math.inf
        groups = _DATA_STREAMS if msg.req_stream_id == 0 else {
            msg.req_stream_id: _DATA_STREAMS.get(msg.req_stream_id, ())
        }
        for ids in groups.values():
            for msgid in ids:
                self.streams.set_interval(self.index, msgid, interval, t)

    def _ignore(self, msg: Any, t: float) -> None:
        pass

    _handlers: ClassVar[dict[int, Callable[[Endpoint, Any, float], None]]] = {
        mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: _setpoint,
        mavlink2.MAVLINK_MSG_ID_COMMAND_LONG: _command_long,
        mavlink2.MAVLINK_MSG_ID_COMMAND_INT: _command_int,
        mavlink2.MAVLINK_MSG_ID_SET_MODE: _set_mode,
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT: _heartbeat,
        mavlink2.MAVLINK_MSG_ID_TIMESYNC: _timesync,
        mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _param_request_list,
        mavlink2.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _param_request_read,
        mavlink2.MAVLINK_MSG_ID_PARAM_SET: _param_set,
        mavlink2.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _mission_request_list,
        mavlink2.MAVLINK_MSG_ID_MISSION_COUNT: _mission_count,
        mavlink2.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: _request_data_stream,
        mavlink2.MAVLINK_MSG_ID_COMMAND_ACK: _ignore,
    }

    # --- events from the vehicle ------------------------------------------------------------

    def flush_events(self, t: float) -> None:
        """Send what the vehicle's state machine asked for: heartbeat, texts, home."""
        v = self.vehicle
        if v.changed:
            v.changed = False
            self.send(self.encoder.heartbeat(self.index))
        if v.texts:
            f = self.framer
            for severity, text in v.texts:
                self.send(f.encode(f.mav.statustext_encode(severity, text.encode()[:50])))
            v.texts.clear()
        if v.home_changed:
            v.home_changed = False
            self.send(self.encoder.home_position(self.index, t))


def _int(x: float) -> int:
    return round(x) if x == x and math.isfinite(x) else -1


def _param_name(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\0", 1)[0]
