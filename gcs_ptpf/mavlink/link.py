"""One vehicle's MAVLink link: connection, parsing, latest state, counters, commands.

A :class:`VehicleLink` owns a transport (:mod:`gcs_ptpf.mavlink.transport`: ``udpin:``,
``udpout:``, ``tcp:``, a serial device ``/dev/ttyUSB0,57600``) and the two codecs on it (the fast
one, :mod:`~gcs_ptpf.mavlink.wire`, and pymavlink through
:mod:`~gcs_ptpf.mavlink.transport_pymavlink`) for exactly one vehicle. It reads
without blocking, keeps the latest state the control loop needs (heartbeat, LOCAL_POSITION_NED
with the vehicle's time_boot_ms, GPS_GLOBAL_ORIGIN, command ACKs), counts what it drops
(packets from other systems, corrupt packets, sequence gaps), and hands every raw packet it
receives or sends to a recorder (the two-way .tlog). Nothing here knows about the control law.
"""

from __future__ import annotations

import contextlib
import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gcs_ptpf.mavlink  # noqa: F401  (selects MAVLink 2 before mavutil loads)
from gcs_ptpf.autopilots import lookup, lookup_name
from gcs_ptpf.frames import Geodetic
from gcs_ptpf.mavlink.header import HEADER_V1, HEADER_V2, IFLAG_SIGNED, MAGIC_V1, MAGIC_V2
from gcs_ptpf.mavlink.modes import is_armed, mode_name
from gcs_ptpf.mavlink.transport import Transport, open_transport
from gcs_ptpf.mavlink.transport_pymavlink import DIALECT, PymavlinkCodec
from gcs_ptpf.mavlink.wire import (
    LOCAL_POSITION_NED,
    Frame,
    decode_local_position_ned,
    msgid,
    pack_accel_setpoint,
    pack_setpoint,
    split_datagram,
)

Recorder = Callable[[bytes], None]

#: our component id: MAV_COMP_ID_MISSIONPLANNER, what ground stations use
GCS_COMPONENT = 190
#: acceleration only; the autopilot keeps its heading (what MAVSDK's set_acceleration_ned sends)
MASK_ACCEL_ONLY = 0x0C3F  # 3135
MAV_FRAME_LOCAL_NED = 1
#: the messages :meth:`VehicleLink._handle` reads fields of from pymavlink's decode; every
#: other frame of a datagram is only checked and counted, or (LOCAL_POSITION_NED) decoded by
#: ``wire`` (a test holds this list to the branches of ``_handle``)
PYMAVLINK_TYPES = ("HEARTBEAT", "COMMAND_ACK", "GPS_GLOBAL_ORIGIN", "HOME_POSITION", "STATUSTEXT",
                   "ADSB_VEHICLE", "PARAM_VALUE")
DECODED_BY_PYMAVLINK = frozenset(msgid(name) for name in PYMAVLINK_TYPES)


def _frame_msgid(raw: bytes) -> int:
    """The message id in a MAVLink frame's header (-1 if too short to say)."""
    if len(raw) >= HEADER_V2 and raw[0] == MAGIC_V2:
        return raw[7] | raw[8] << 8 | raw[9] << 16
    if len(raw) >= HEADER_V1 and raw[0] == MAGIC_V1:
        return raw[5]
    return -1


#: MAV_PARAM_TYPE -> struct format of the integer types (a bytewise value holds them in its first bytes)
_PARAM_INT_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def _header_ids(raw: bytes) -> tuple[int, int, int] | None:
    """(system id, component id, sequence) from a MAVLink frame's header (None if too short)."""
    if len(raw) >= HEADER_V2 and raw[0] == MAGIC_V2:
        return raw[5], raw[6], raw[4]
    if len(raw) >= HEADER_V1 and raw[0] == MAGIC_V1:
        return raw[3], raw[4], raw[2]
    return None


@dataclass
class Heartbeat:
    time: float  # local monotonic receive time
    autopilot: int
    mav_type: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return is_armed(self.base_mode)

    @property
    def mode(self) -> str:
        return mode_name(self.autopilot, self.mav_type, self.base_mode, self.custom_mode)


@dataclass
class LocalState:
    """The latest LOCAL_POSITION_NED: vehicle-local NED position/velocity and its stamps."""

    time_boot_ms: int
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    received: float  # local monotonic receive time
    seq: int  # count of these messages received


@dataclass
class Ack:
    command: int
    result: int
    time: float


@dataclass
class LinkCounters:
    received: int = 0
    sent: int = 0
    bad: int = 0
    foreign: int = 0
    seq_gaps: int = 0
    local_positions: int = 0
    send_errors: int = 0
    spoofed: int = 0  # valid frames with our vehicle's system id from another address (udpin)
    unsigned: int = 0  # with a signing key: unsigned frames refused
    bad_signature: int = 0  # with a signing key: wrong signatures and replays refused

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class VehicleLink:
    """A MAVLink link to one vehicle (see module doc)."""

    index: int
    endpoint: str
    sysid: int
    gcs_sysid: int = 255
    autopilot_override: str | None = None  # "px4" / "ardupilot" / None (detect)
    recorder: Recorder | None = None
    clock: Callable[[], float] = time.monotonic
    signing_key: bytes | None = field(default=None, repr=False)  # MAVLink 2 signing (32 bytes)
    transport: Transport = field(init=False, repr=False)
    codec: PymavlinkCodec = field(init=False, repr=False)
    heartbeat: Heartbeat | None = field(init=False, default=None)
    local: LocalState | None = field(init=False, default=None)
    origin: Geodetic | None = field(init=False, default=None)
    home: Geodetic | None = field(init=False, default=None)
    acks: dict[int, Ack] = field(init=False, default_factory=dict)
    counters: LinkCounters = field(init=False, default_factory=LinkCounters)
    statustext: list[str] = field(init=False, default_factory=list)
    _last_seq: int | None = field(init=False, default=None)
    _rate_t0: float = field(init=False, default=0.0)
    _rate_n0: int = field(init=False, default=0)
    _mavlink2: bool = field(init=False, default=False)
    _source: tuple[int, int] = field(init=False, default=(255, GCS_COMPONENT))
    _pinned: tuple[str, int] | None = field(init=False, default=None)
    _pinned_seen: float = field(init=False, default=-math.inf)  # last frame of ours from it
    _quarantine: bool = field(init=False, default=False)  # handling a datagram from elsewhere
    _newcomer_heartbeat: bool = field(init=False, default=False)
    _spoofers: set[tuple[str, int]] = field(init=False, default_factory=set)
    #: wall s the pinned address must be silent before another may take its place (the runner
    #: sets it from flight.telemetry_timeout)
    pin_timeout: float = field(init=False, default=0.5)
    #: (kind, info) of what a test or the runner should hear about: "spoofed", "address_moved"
    on_event: Callable[[str, dict[str, Any]], None] | None = field(init=False, default=None)
    rate_hz: float = field(init=False, default=0.0)
    adsb: dict[int, Any] = field(init=False, default_factory=dict)
    #: a signed frame came from our vehicle while this link has no key (it ignores signatures)
    saw_signed: bool = field(init=False, default=False)
    #: PARAM_VALUE answers: name -> (value as sent, MAV_PARAM_TYPE, receive time); see param()
    params: dict[str, tuple[float, int, float]] = field(init=False, default_factory=dict)
    on_local: Callable[[VehicleLink, LocalState], None] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        try:
            self.transport = open_transport(self.endpoint, self.clock)
        except (OSError, ValueError) as exc:
            raise ConnectionError(f"vehicle {self.index + 1}: cannot open {self.endpoint!r}: {exc}") from exc
        self.codec = PymavlinkCodec(self.transport, self.gcs_sysid, GCS_COMPONENT)
        self._mavlink2 = self.codec.mavlink2
        self._source = self.codec.source  # (our system, component): fixed for the link's life
        self._rate_t0 = self.clock()
        if self.signing_key is not None:
            if len(self.signing_key) != 32 or not self._mavlink2:
                self.close()
                raise ConnectionError(f"vehicle {self.index + 1}: MAVLink 2 signing needs a 32-byte key")
            # Everything sent is signed (pymavlink: the fast wire path is not used, see
            # send_accel_setpoint); every unsigned, badly signed or replayed frame is refused
            # and counted (_parse). One link id per vehicle link.
            self.codec.setup_signing(self.signing_key, link_id=(self.index % 255) + 1)

    # --- I/O -----------------------------------------------------------------------------

    def fileno(self) -> int:
        """The descriptor to wait on (select/poll), -1 while there is none (TCP reconnecting)."""
        return self.transport.fileno()

    def descriptor(self) -> tuple[int, int]:
        """(generation, descriptor): the generation changes whenever the transport replaced its
        socket (a TCP reconnect reuses the old number), so a selector knows to re-register."""
        return self.transport.generation, self.transport.fileno()

    def poll(self, max_packets: int = 256) -> int:
        """Read and handle everything available now, without blocking; returns messages handled."""
        handled = 0
        datagram = self.transport.datagram
        for _ in range(max_packets):
            try:
                got = self.transport.read()
            except OSError:
                break  # e.g. a TCP peer that refuses the reconnection: tried again later
            if got is None:
                break
            data, addr = got
            if addr is not None and self._pinned is not None and addr != self._pinned:
                handled += self._from_elsewhere(data, addr)
                continue
            if datagram and not self.codec.verifies_signatures:
                # whole frames: framed here (the hot ones), pymavlink for the rest
                n, ours = self._handle_datagram(data)
            else:  # a byte stream (TCP, serial): pymavlink reassembles frames across reads
                n, ours = self._parse(data)
                if datagram:
                    self._drop_partial()
            handled += n
            if addr is not None and ours:
                self._pin(addr)
                self._pinned_seen = self.clock()
        return handled

    def _from_elsewhere(self, data: bytes, addr: tuple[str, int]) -> int:
        """A datagram from an address other than the pinned one (udpin links).

        Frames of other systems are counted foreign as always. A valid frame with our vehicle's
        system id is counted ``spoofed`` and never believed nor answered: one forged datagram
        must not redirect the setpoint stream. The address moves only when the pinned one has
        been silent longer than ``pin_timeout`` and the newcomer sends a heartbeat (a vehicle
        whose companion computer restarted on another port)."""
        self._quarantine, self._newcomer_heartbeat = True, False
        before = self.counters.spoofed
        try:
            n, _ours = self._parse(data)
            self._drop_partial()
        finally:
            self._quarantine = False
        if self.counters.spoofed > before and addr not in self._spoofers:
            self._spoofers.add(addr)
            self._emit("spoofed", address=f"{addr[0]}:{addr[1]}", pinned=self._pinned_name())
        silent = self.clock() - self._pinned_seen
        if self._newcomer_heartbeat and silent > self.pin_timeout:
            old = self._pinned_name()
            self._pinned = None
            self._pin(addr)
            self._pinned_seen = self.clock()
            self._spoofers.discard(addr)
            self._emit("address_moved", address=f"{addr[0]}:{addr[1]}", previous=old,
                       silent_s=round(silent, 3))
        return n

    def _pinned_name(self) -> str | None:
        return None if self._pinned is None else f"{self._pinned[0]}:{self._pinned[1]}"

    @property
    def pinned_address(self) -> str | None:
        """udpin: "host:port" the vehicle speaks from, every send goes to (None elsewhere)."""
        return self._pinned_name()

    def _emit(self, kind: str, **info: Any) -> None:
        if self.on_event is not None:
            with contextlib.suppress(Exception):  # a reporting hook must never stop the loop
                self.on_event(kind, info)

    def _parse(self, data: bytes) -> tuple[int, bool]:
        """pymavlink parses ``data``; (messages handled, any from our vehicle)."""
        try:
            msgs = self.codec.parse(data)
        except Exception:  # a parser error must never stop the loop
            self.counters.bad += 1
            return 0, False
        ours = False
        n = 0
        for msg in msgs:
            n += 1
            ours = self._handle(msg) or ours
        return n, ours

    def _drop_partial(self) -> None:
        """A frame cut short at the end of a datagram is garbage, never the start of the next
        datagram (UDP carries whole frames): pymavlink would splice the two, and a truncated
        packet would swallow the good one after it. Count it bad and forget it."""
        if self.codec.pending():
            self.counters.bad += 1
            self.codec.reset()

    def _handle_datagram(self, data: bytes) -> tuple[int, bool]:
        """The hot frames (telemetry the loop reads or ignores) checked and decoded in
        :mod:`~gcs_ptpf.mavlink.wire`; the others, and anything malformed, by pymavlink (and
        what it was left holding of a cut frame dropped, see _drop_partial)."""
        n = 0
        ours = False
        parsed = False
        for f in split_datagram(data):
            if isinstance(f, bytes):
                k, o = self._parse(f)
                parsed = True
            elif f.msgid in DECODED_BY_PYMAVLINK:
                k, o = self._parse(f.raw)
                parsed = True
            else:
                k, o = 1, self._handle_frame(f)
            n += k
            ours = ours or o
        if parsed:  # whole frames parse to nothing left over: only pymavlink's input can
            self._drop_partial()
        return n, ours

    def _pin(self, addr: tuple[str, int]) -> None:
        """Send only to the address our vehicle speaks from.

        A foreign system talking to our port must not receive our setpoints and commands (what
        pymavlink's ``udpin`` did: it writes to every sender): the link answers the address
        that last delivered a message from the expected system.
        """
        if addr != self._pinned:
            self.transport.pin(addr)
            self._pinned = addr

    def _account(self, raw: bytes, src: int, comp: int, seq: int) -> bool:
        """Record a received frame and count it; True if it is from our vehicle's system."""
        if self._quarantine and src == self.sysid:
            # our system id from an address that is not our vehicle's: counted, not recorded
            # (a replay of the .tlog, which has no addresses, would take it for the vehicle's)
            self.counters.spoofed += 1
            if _frame_msgid(raw) == 0 and comp == 1:
                self._newcomer_heartbeat = True
            return False
        if self.recorder is not None:
            self.recorder(raw)
        if src != self.sysid:
            self.counters.foreign += 1
            return False
        self.counters.received += 1
        if comp == 1:
            if self._last_seq is not None:
                gap = (seq - self._last_seq - 1) % 256
                if 0 < gap < 128:
                    self.counters.seq_gaps += gap
            self._last_seq = seq
        return True

    def _on_local(self, time_boot_ms: int, position: tuple[float, float, float],
                  velocity: tuple[float, float, float], now: float) -> None:
        """A LOCAL_POSITION_NED: the latest state (a non-finite one is counted bad, not kept)."""
        if not all(map(math.isfinite, position + velocity)):
            self.counters.bad += 1
            return
        self.counters.local_positions += 1
        self.local = LocalState(time_boot_ms, position, velocity, now, self.counters.local_positions)
        if now - self._rate_t0 >= 1.0:
            self.rate_hz = (self.counters.local_positions - self._rate_n0) / (now - self._rate_t0)
            self._rate_t0, self._rate_n0 = now, self.counters.local_positions
        if self.on_local is not None:
            self.on_local(self, self.local)

    def _handle_frame(self, f: Frame) -> bool:
        """A frame framed and CRC-checked by :func:`split_datagram` (see DECODED_BY_PYMAVLINK)."""
        if not self._account(f.raw, f.sysid, f.compid, f.seq):
            return False
        if f.msgid == LOCAL_POSITION_NED.msgid:
            t, pos, vel = decode_local_position_ned(f.payload)
            self._on_local(t, pos, vel, self.clock())
        return True

    def _handle(self, msg: Any) -> bool:
        """Handle one message; True if it came from our vehicle's system."""
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")):  # refused by the signing key
                raw = bytes(getattr(msg, "data", b"") or b"")
                if len(raw) > 2 and raw[0] == MAGIC_V2 and raw[2] & IFLAG_SIGNED:
                    self.counters.bad_signature += 1  # a wrong key, or a replay
                else:
                    self.counters.unsigned += 1
            else:
                self.counters.bad += 1
            return False
        raw = bytes(msg.get_msgbuf())
        # From the frame's own header: pymavlink gives a message id its dialect does not know
        # (PX4 v1.14 sends 8, 380, 410, 411) system, component and sequence 0, which counted
        # our own vehicle's frames as foreign.
        ids = _header_ids(raw)
        src, comp, seq = ids if ids is not None else (msg.get_srcSystem(), msg.get_srcComponent(),
                                                      msg.get_seq())
        if not self._account(raw, src, comp, seq):
            return False
        if self.signing_key is None and len(raw) > 2 and raw[0] == MAGIC_V2 and raw[2] & IFLAG_SIGNED:
            self.saw_signed = True  # the vehicle signs: it will refuse our unsigned commands
        now = self.clock()
        if mtype == "LOCAL_POSITION_NED":
            self._on_local(int(msg.time_boot_ms), (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), now)
        elif mtype == "HEARTBEAT":
            if msg.get_srcComponent() != 1 and (
                    self.heartbeat is not None
                    or lookup(msg.autopilot) is None):
                return True  # a camera, gimbal or companion: not the autopilot
            if msg.autopilot == 8:  # MAV_AUTOPILOT_INVALID: another GCS or a companion computer
                return True
            self.heartbeat = Heartbeat(now, msg.autopilot, msg.type, msg.base_mode, msg.custom_mode,
                                       msg.system_status)
        elif mtype == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self.gcs_sysid):
                self.acks[msg.command] = Ack(msg.command, msg.result, now)
        elif mtype == "GPS_GLOBAL_ORIGIN":
            try:
                self.origin = Geodetic.from_mavlink(msg.latitude, msg.longitude, msg.altitude)
            except ValueError:
                self.counters.bad += 1
        elif mtype == "HOME_POSITION":
            try:
                self.home = Geodetic.from_mavlink(msg.latitude, msg.longitude, msg.altitude)
            except ValueError:
                self.counters.bad += 1
        elif mtype == "STATUSTEXT":
            self.statustext.append(str(msg.text))
            del self.statustext[:-20]
        elif mtype == "ADSB_VEHICLE":
            self.adsb[msg.ICAO_address] = (now, msg)
        elif mtype == "PARAM_VALUE":
            pid = msg.param_id
            name = pid.decode("ascii", "replace") if isinstance(pid, bytes) else str(pid)
            self.params[name.rstrip("\0")] = (float(msg.param_value), int(msg.param_type), now)
        return True

    def _send(self, msg: Any) -> None:
        """``msg`` (a dialect message) encoded, signed if signing is on, sent by pymavlink."""
        try:
            raw = self.codec.send(msg)
        except OSError:  # a dead TCP peer or serial port: the watchdog reports the vehicle lost
            self.counters.send_errors += 1
            return
        self.counters.sent += 1
        if self.recorder is not None:
            self.recorder(raw)

    def _write(self, buf: bytes) -> None:
        """Send a frame packed here with the link's sequence number, as ``codec.send`` does."""
        try:
            self.codec.write_frame(buf)
        except OSError:
            self.counters.send_errors += 1
            return
        self.counters.sent += 1
        if self.recorder is not None:
            self.recorder(buf)

    # --- identity --------------------------------------------------------------------------

    @property
    def autopilot(self) -> str | None:
        """The registered autopilot's name ('px4', 'ardupilot', see gcs_ptpf.autopilots): the
        override, else what the heartbeat says ("autopilot N" if unknown; None until one)."""
        if self.autopilot_override:
            return self.autopilot_override
        if self.heartbeat is None:
            return None
        ap = lookup(self.heartbeat.autopilot)
        return ap.name if ap is not None else f"autopilot {self.heartbeat.autopilot}"

    def _params_bytewise(self) -> bool:
        ap = lookup_name(self.autopilot)
        return ap is not None and ap.params_bytewise

    def heartbeat_age(self) -> float:
        return math.inf if self.heartbeat is None else self.clock() - self.heartbeat.time

    # --- sending ---------------------------------------------------------------------------

    def send_heartbeat(self) -> None:
        """A GCS heartbeat (MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID): PX4 and ArduPilot want one."""
        self._send(DIALECT.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def send_accel_setpoint(self, time_boot_ms: int, accel_ned: tuple[float, float, float]) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, acceleration only, in the vehicle's LOCAL_NED frame."""
        codec = self.codec
        ax, ay, az = accel_ned
        if not self._mavlink2 or codec.signs_outgoing:
            self._send(DIALECT.MAVLink_set_position_target_local_ned_message(
                time_boot_ms & 0xFFFFFFFF, self.sysid, 1, MAV_FRAME_LOCAL_NED, MASK_ACCEL_ONLY,
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, ax, ay, az, 0.0, 0.0))
            return
        # the loop's one message per vehicle and tick: packed by ``wire``, as pymavlink would
        src, comp = self._source
        self._write(pack_accel_setpoint(codec.seq, src, comp, self.sysid, time_boot_ms,
                                        MAV_FRAME_LOCAL_NED, MASK_ACCEL_ONLY, ax, ay, az))

    def send_setpoint(self, time_boot_ms: int, type_mask: int, pos_ned: tuple[float, float, float],
                      vel_ned: tuple[float, float, float], accel_ned: tuple[float, float, float]) -> None:
        """SET_POSITION_TARGET_LOCAL_NED with the fields ``type_mask`` enables (3135 acceleration
        only, 3079 velocity + acceleration, 3072 position + velocity + acceleration)."""
        if type_mask == MASK_ACCEL_ONLY:
            self.send_accel_setpoint(time_boot_ms, accel_ned)
            return
        codec = self.codec
        if not self._mavlink2 or codec.signs_outgoing:
            self._send(DIALECT.MAVLink_set_position_target_local_ned_message(
                time_boot_ms & 0xFFFFFFFF, self.sysid, 1, MAV_FRAME_LOCAL_NED, type_mask,
                *pos_ned, *vel_ned, *accel_ned, 0.0, 0.0))
            return
        src, comp = self._source
        self._write(pack_setpoint(codec.seq, src, comp, self.sysid, time_boot_ms,
                                  MAV_FRAME_LOCAL_NED, type_mask, pos_ned, vel_ned, accel_ned))

    def send_command(self, command: int, params: tuple[float, ...], confirmation: int = 0) -> None:
        """COMMAND_LONG to the autopilot; the ACK lands in :attr:`acks`."""
        p = (list(params) + [0.0] * 7)[:7]
        self.acks.pop(command, None)
        self._send(DIALECT.MAVLink_command_long_message(self.sysid, 1, command, confirmation, *p))

    def send_set_mode(self, custom_mode: int) -> None:
        """SET_MODE (id 11), which ArduPilot also accepts; PX4 prefers MAV_CMD_DO_SET_MODE."""
        self._send(DIALECT.MAVLink_set_mode_message(self.sysid, 1, custom_mode))

    def request_interval(self, message_id: int, rate_hz: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): ``message_id`` at ``rate_hz``."""
        self.send_command(511, (float(message_id), 1e6 / rate_hz if rate_hz > 0 else -1.0))

    def request_message(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE (512): send ``message_id`` once."""
        self.send_command(512, (float(message_id),))

    def set_param(self, name: str, value: float, param_type: int) -> None:
        """PARAM_SET of ``name``; the vehicle answers with PARAM_VALUE (see :meth:`param`).

        PX4 carries integer types bytewise in the float (MAVLink's PARAM_VALUE convention);
        ArduPilot takes the value as a float whatever its type.
        """
        v = float(value)
        if self._params_bytewise() and param_type in _PARAM_INT_TYPES:
            v = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        self._send(DIALECT.MAVLink_param_set_message(self.sysid, 1, name.encode("ascii"), v, param_type))

    def request_param(self, name: str) -> None:
        """PARAM_REQUEST_READ of ``name``; the answer lands in :attr:`params` (see :meth:`param`)."""
        self._send(DIALECT.MAVLink_param_request_read_message(self.sysid, 1, name.encode("ascii"), -1))

    def param(self, name: str) -> float | None:
        """Parameter ``name`` as a number, once a PARAM_VALUE brought it: PX4 sends integer types
        bytewise (the int bits in the float), ArduPilot casts them (its value is the number)."""
        got = self.params.get(name)
        if got is None:
            return None
        value, kind, _t = got
        if self._params_bytewise() and kind in _PARAM_INT_TYPES:
            fmt = _PARAM_INT_TYPES[kind]
            raw = struct.pack("<f", value)
            return float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])
        return value

    def close(self) -> None:
        with contextlib.suppress(Exception):  # closed twice, a dead serial port: nothing to do
            self.transport.close()
